//! The maneuvering law over shared memory: the paper's C4v maneuver vector to 1e-9, and the
//! moving-frame symmetry error that falls only when the anchor turns with the formation.

use e2e::{Namespace, TempDir, case, case_scenario, leftovers, points, run};

fn run_case(extra: &[&str]) -> serde_json::Value {
    let case = case("21_n4_maneuver_rotated.json");
    let dir = TempDir::new("maneuver");
    let scenario = dir.path().join("scenario.toml");
    std::fs::write(&scenario, case_scenario(&case)).unwrap();
    let ns = Namespace::unique();
    let mut args = vec!["--scenario", scenario.to_str().unwrap()];
    args.extend_from_slice(extra);
    let done = run(&ns, &args);
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
    done.report
}

#[test]
fn paper_maneuver_vector_equals_its_euler_result() {
    let case = case("21_n4_maneuver_rotated.json");
    let r = run_case(&[]);
    assert_eq!(r["law"], "maneuver");
    assert_eq!(r["timing"]["degraded_ticks"].as_u64(), Some(0), "{r}");
    let got = points(&r["final_positions"]);
    let want = points(&case["expected"]["p_euler"]);
    let scale = want.iter().flatten().fold(1.0f64, |m, v| m.max(v.abs()));
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        for k in 0..2 {
            assert!(
                (g[k] - w[k]).abs() <= 1e-9 * scale,
                "agent {} coordinate {k}: run {} vs Euler {}",
                i + 1,
                g[k],
                w[k]
            );
        }
    }
    // The report carries the reference's final pose, and measures symmetry in its frame.
    let reference = &r["reference"];
    let t = r["t"].as_f64().unwrap();
    let traj = &case["trajectory"];
    let theta = traj["theta0"].as_f64().unwrap()
        + traj["omega0"].as_f64().unwrap() * t
        + traj["omega1"].as_f64().unwrap() * (traj["nu"].as_f64().unwrap() * t).sin()
            / traj["nu"].as_f64().unwrap();
    assert!(
        (reference["theta"].as_f64().unwrap() - theta).abs() < 1e-9,
        "{reference}"
    );
    let expected = case["expected"]["sym_euler"]["cnv_full"].as_f64().unwrap();
    let cnv = r["symmetry"]["cnv_full"].as_f64().unwrap();
    assert!(
        (cnv - expected).abs() <= 1e-6 * expected,
        "cnv_full {cnv} vs {expected}"
    );
}

#[test]
fn only_the_rotated_anchor_converges_in_the_moving_frame() {
    let rotated = run_case(&["--steps", "6000"]);
    let none = run_case(&["--steps", "6000", "--maneuver-anchor", "none"]);
    let reduction = |r: &serde_json::Value| r["symmetry"]["cnv_reduction"].as_f64().unwrap();
    assert!(
        reduction(&rotated) < 1e-3,
        "rotated: {}",
        reduction(&rotated)
    );
    assert!(reduction(&none) > 0.1, "none: {}", reduction(&none));
}
