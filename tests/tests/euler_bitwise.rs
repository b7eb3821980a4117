//! A fault-free lockstep run is forward Euler of the law, bit for bit: the run's final
//! positions equal `Formation::euler` computed in this process from the same scenario.

use e2e::{Namespace, TempDir, leftovers, points, run};
use scenario::Scenario;

fn check(scenario_toml: &str) {
    let scenario = Scenario::from_toml(scenario_toml).unwrap();
    let setup = scenario.build().unwrap();
    let expected = setup.formation.euler(
        &setup.initial,
        scenario.formation.dt,
        scenario.formation.steps,
    );

    let dir = TempDir::new("euler");
    let file = dir.path().join("scenario.toml");
    std::fs::write(&file, scenario_toml).unwrap();
    let ns = Namespace::unique();
    let done = run(&ns, &["--scenario", file.to_str().unwrap()]);
    let r = &done.report;
    assert_eq!(r["ticks"].as_u64(), Some(scenario.formation.steps));
    assert_eq!(r["timing"]["degraded_ticks"].as_u64(), Some(0), "{r}");
    e2e::assert_bitwise_equal(&points(&r["final_positions"]), &expected);
    assert_eq!(leftovers(&ns), Vec::<std::path::PathBuf>::new());
}

#[test]
fn augmented_n8() {
    check("n = 8\nsteps = 400\nseed = 7\n");
}

#[test]
fn rotational_n5_with_a_removed_middle_edge() {
    check("n = 5\nlaw = \"rotational\"\nremoved_edge = [3, 4]\nsteps = 300\nseed = 3\n");
}

const MANEUVER_N6: &str = "n = 6\nlaw = \"maneuver\"\ndt = 0.02\nsteps = 500\n";
const MOVING_REFERENCE: &str =
    "[reference]\nv0 = [0.3, -0.1]\nomega0 = 0.2\nalpha0 = 0.05\nnu = 0.5\n";

#[test]
fn maneuver_n6_moving_reference() {
    check(&format!("{MANEUVER_N6}{MOVING_REFERENCE}"));
}

#[test]
fn maneuver_n6_moving_reference_tangent_named() {
    check(&format!(
        "{MANEUVER_N6}maneuver_feedforward = \"tangent\"\n{MOVING_REFERENCE}"
    ));
}

#[test]
fn maneuver_n6_moving_reference_secant() {
    check(&format!(
        "{MANEUVER_N6}maneuver_feedforward = \"secant\"\n{MOVING_REFERENCE}"
    ));
}
