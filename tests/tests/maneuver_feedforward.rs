//! The maneuver law's two feed-forwards through the real processes, and `leader = "auto"`.
//!
//! The secant feed-forward follows the C4v maneuver's reference exactly, so the moving
//! formation converges to rounding at any stable step; the tangent one (the paper's law) stays
//! at the plateau `supervisor analyze` predicts, first order in `dt`.

use std::path::{Path, PathBuf};

use e2e::{Namespace, TempDir, leftovers, run, supervisor};

fn c4v_maneuver() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/c4v-maneuver.toml")
}

/// `supervisor analyze --json` with `args`.
fn analyze(args: &[&str]) -> serde_json::Value {
    let out = supervisor()
        .arg("analyze")
        .arg("--json")
        .args(args)
        .output()
        .expect("the supervisor starts");
    assert!(
        out.status.success(),
        "analyze {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("analyze prints JSON")
}

/// A lockstep run of the C4v maneuver for 200 s of simulated time at `dt`.
fn run_200_s(feedforward: &str, dt: f64) -> serde_json::Value {
    let scenario = c4v_maneuver();
    let steps = (200.0 / dt).round().to_string();
    let dt = dt.to_string();
    let ns = Namespace::unique();
    let done = run(
        &ns,
        &[
            "--scenario",
            scenario.to_str().expect("a UTF-8 path"),
            "--maneuver-feedforward",
            feedforward,
            "--dt",
            &dt,
            "--steps",
            &steps,
        ],
    );
    assert_eq!(leftovers(&ns), Vec::<PathBuf>::new());
    let r = done.report;
    assert_eq!(r["timing"]["degraded_ticks"].as_u64(), Some(0), "{r}");
    assert_eq!(r["ticks"].as_u64().map(|t| t.to_string()), Some(steps));
    assert_eq!(r["maneuver_feedforward"], feedforward, "{r}");
    r
}

#[test]
fn the_secant_feedforward_converges_to_rounding_at_every_dt() {
    for dt in [0.02, 0.01, 0.005] {
        let r = run_200_s("secant", dt);
        let cnv = r["symmetry"]["cnv_full"].as_f64().expect("a number");
        eprintln!("secant, dt {dt}: cnv_full {cnv:e}");
        assert!(cnv < 1e-9, "secant at dt {dt}: cnv_full {cnv:e}");
    }
}

#[test]
fn the_tangent_feedforward_stays_at_the_plateau_analyze_predicts() {
    let scenario = c4v_maneuver();
    let scenario = scenario.to_str().expect("a UTF-8 path");
    // The scenario as it is (80 s at dt = 0.02): the figure the paper's law always gave.
    let today = analyze(&["--scenario", scenario]);
    assert_eq!(today["maneuver_feedforward"], "tangent", "{today}");
    let ns = Namespace::unique();
    let r = run(&ns, &["--scenario", scenario]).report;
    assert_eq!(leftovers(&ns), Vec::<PathBuf>::new());
    assert_eq!(r["maneuver_feedforward"], "tangent", "{r}");
    let cnv = r["symmetry"]["cnv_full"].as_f64().expect("a number");
    assert!((cnv / 1.16e-3 - 1.0).abs() < 0.01, "tangent, 80 s: {cnv:e}");
    let predicted = today["tangent_plateau"]["cnv_full"]
        .as_f64()
        .expect("analyze predicts the tangent's plateau");
    assert!(
        (cnv / predicted - 1.0).abs() < 0.01,
        "tangent, 80 s: cnv_full {cnv:e}, predicted {predicted:e}"
    );
    // 200 s at each dt: the plateau is first order in dt, as predicted.
    for dt in [0.02, 0.01, 0.005] {
        let r = run_200_s("tangent", dt);
        let cnv = r["symmetry"]["cnv_full"].as_f64().expect("a number");
        let steps = (200.0 / dt).round().to_string();
        let a = analyze(&[
            "--scenario",
            scenario,
            "--dt",
            &dt.to_string(),
            "--steps",
            &steps,
        ]);
        let predicted = a["tangent_plateau"]["cnv_full"].as_f64().expect("a number");
        let per_dt = a["tangent_plateau"]["per_dt"].as_f64().expect("a number");
        eprintln!("tangent, dt {dt}: cnv_full {cnv:e}, predicted {predicted:e} ({per_dt} dt)");
        assert!(
            (cnv / predicted - 1.0).abs() < 0.01,
            "tangent at dt {dt}: cnv_full {cnv:e}, predicted {predicted:e}"
        );
        assert!(
            cnv > 1e-3 * dt,
            "tangent at dt {dt}: {cnv:e} is below its plateau"
        );
    }
}

/// Least-squares slope of `ln y` against `t`.
fn log_slope(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    let (st, sy) = points
        .iter()
        .fold((0.0, 0.0), |(st, sy), (t, y)| (st + t, sy + y.ln()));
    let (mt, my) = (st / n, sy / n);
    let (num, den) = points.iter().fold((0.0, 0.0), |(num, den), (t, y)| {
        (num + (t - mt) * (y.ln() - my), den + (t - mt) * (t - mt))
    });
    num / den
}

#[test]
fn leader_auto_at_n12_takes_a_middle_agent_and_decays_at_its_lambda_min() {
    let a = analyze(&["--n", "12", "--leader", "auto"]);
    assert_eq!(a["leader"], 6, "{a}");
    assert_eq!(a["leader_choice"]["leader"], 6, "{a}");
    assert_eq!(a["leader_choice"]["worst"], 1, "{a}");
    let lambda_min = a["lambda_min"].as_f64().expect("a number");
    assert_eq!(a["leader_choice"]["lambda_min"].as_f64(), Some(lambda_min));
    let worst = a["leader_choice"]["worst_lambda_min"]
        .as_f64()
        .expect("a number");
    assert!(lambda_min > 2.5 * worst, "{a}");

    let dir = TempDir::new("leader-auto");
    let log = dir.path().join("run.jsonl");
    let ns = Namespace::unique();
    let r = run(
        &ns,
        &[
            "--n",
            "12",
            "--leader",
            "auto",
            "--steps",
            "8000",
            "--log",
            log.to_str().expect("a UTF-8 path"),
            "--log-every",
            "100",
        ],
    )
    .report;
    assert_eq!(leftovers(&ns), Vec::<PathBuf>::new());
    assert_eq!(r["leader"], 6, "{r}");
    assert_eq!(r["leader_choice"]["leader"], 6, "{r}");
    assert_eq!(r["leader_choice"]["worst"], 1, "{r}");
    assert_eq!(r["theory"]["lambda_min"].as_f64(), Some(lambda_min));
    // The decay rate of cnv_full over the run's second half, once the faster modes are gone.
    let text = std::fs::read_to_string(&log).expect("the run wrote its log");
    let points: Vec<(f64, f64)> = text
        .lines()
        .map(|line| serde_json::from_str::<serde_json::Value>(line).expect("a JSON line"))
        .filter(|v| v["kind"] == "tick")
        .filter_map(|v| Some((v["t"].as_f64()?, v["symmetry"]["cnv_full"].as_f64()?)))
        .filter(|(t, _)| *t >= 200.0)
        .collect();
    assert!(points.len() > 20, "{} points", points.len());
    let rate = -log_slope(&points);
    eprintln!("leader auto: decay rate {rate:.6} /s, lambda_min {lambda_min:.6} /s");
    assert!(
        (rate / lambda_min - 1.0).abs() < 0.01,
        "measured decay rate {rate}, lambda_min {lambda_min}"
    );
}
