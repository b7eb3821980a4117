//! Lockstep over shared memory equals forward Euler of the law: for the paper's static-law
//! vectors, the run's final positions match the independently computed Euler result to 1e-9.

use e2e::{Namespace, TempDir, case, case_scenario, leftovers, points, run};

fn check(file: &str) {
    let case = case(file);
    let dir = TempDir::new("case");
    let scenario = dir.path().join("scenario.toml");
    std::fs::write(&scenario, case_scenario(&case)).unwrap();
    let ns = Namespace::unique();
    let done = run(&ns, &["--scenario", scenario.to_str().unwrap()]);
    let r = &done.report;

    let steps = case["steps"].as_u64().unwrap();
    assert_eq!(r["mode"], "lockstep");
    assert_eq!(r["ticks"].as_u64(), Some(steps));
    assert_eq!(r["stopped"], false);
    assert_eq!(r["timing"]["degraded_ticks"].as_u64(), Some(0), "{r}");
    let n = case["n"].as_u64().unwrap() as usize;
    assert_eq!(r["n"].as_u64(), Some(n as u64));
    for a in r["agents"].as_array().unwrap() {
        assert_eq!(a["commands"].as_u64(), Some(steps), "{a}");
    }

    let got = points(&r["final_positions"]);
    let want = points(&case["expected"]["p_euler"]);
    assert_eq!(got.len(), n);
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        for k in 0..2 {
            let tol = 1e-9 * w[k].abs().max(1.0);
            assert!(
                (g[k] - w[k]).abs() <= tol,
                "{file}: agent {} coordinate {k}: run {} vs Euler {} (diff {:e})",
                i + 1,
                g[k],
                w[k],
                (g[k] - w[k]).abs()
            );
        }
    }
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
}

#[test]
fn c4v_augmented() {
    check("03_n4_paper_c4v_augmented.json");
}

#[test]
fn c6_rotational() {
    check("06_n6_paper_ex2_rotational.json");
}

#[test]
fn c6_free_reflection() {
    check("07_n6_paper_ex3_free_reflection.json");
}

#[test]
fn c6v_augmented() {
    check("08_n6_paper_ex4_augmented.json");
}
