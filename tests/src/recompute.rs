//! What a run must have computed, and the report's side to compare it with: the paper's test
//! vectors, the scenario of a test's flags, forward Euler with the held ticks, the report's
//! positions, held ticks and fault log, and the check that the positions are forward Euler's.

use std::path::Path;

use formation::Vector2;
use scenario::{ScenarioArgs, Setup};

/// A paper test vector from `tests/data/`.
pub fn case(file: &str) -> serde_json::Value {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data")
        .join(file);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{} is not JSON: {e}", path.display()))
}

/// The scenario TOML of a test vector (its conventions mapped to the scenario's fields).
pub fn case_scenario(case: &serde_json::Value) -> String {
    let num = |key: &str| {
        case[key]
            .as_f64()
            .unwrap_or_else(|| panic!("case lacks {key}"))
    };
    let law = case["law"]
        .as_str()
        .expect("case has a law")
        .replace('_', "-");
    let orientation = match case["convention"]["orientation"].as_i64() {
        Some(-1) => "cw",
        _ => "ccw",
    };
    let mut toml = format!(
        "n = {}\nlaw = \"{law}\"\nphi0 = {:?}\norientation = \"{orientation}\"\ndt = {:?}\nsteps = {}\n",
        case["n"].as_u64().expect("case has n"),
        case["convention"]["phi0"].as_f64().expect("case has phi0"),
        num("dt"),
        case["steps"].as_u64().expect("case has steps"),
    );
    if let Some(l) = case["leader"].as_u64() {
        toml.push_str(&format!("leader = {l}\n"));
    }
    if let Some(e) = case["removed_edge"].as_array() {
        let e: Vec<u64> = e.iter().filter_map(|v| v.as_u64()).collect();
        toml.push_str(&format!("removed_edge = [{}, {}]\n", e[0], e[1]));
    }
    let points: Vec<String> = case["p0"]
        .as_array()
        .expect("case has p0")
        .iter()
        .map(|p| {
            format!(
                "[{:?}, {:?}]",
                p[0].as_f64().unwrap(),
                p[1].as_f64().unwrap()
            )
        })
        .collect();
    toml.push_str(&format!("initial = [{}]\n", points.join(", ")));
    if let Some(anchor) = case["anchor"].as_str() {
        toml.push_str(&format!("maneuver_anchor = \"{anchor}\"\n[reference]\n"));
        for (key, value) in case["trajectory"]
            .as_object()
            .expect("a maneuver case has a trajectory")
        {
            toml.push_str(&format!("{key} = {value}\n"));
        }
    }
    toml
}

/// `[[x, y], ...]` from JSON.
pub fn points(v: &serde_json::Value) -> Vec<[f64; 2]> {
    v.as_array()
        .expect("an array of points")
        .iter()
        .map(|p| {
            [
                p[0].as_f64().expect("x is a number"),
                p[1].as_f64().expect("y is a number"),
            ]
        })
        .collect()
}

/// A run's positions equal recomputed ones bit for bit (the plant and a forward Euler loop do
/// the same f64 operations; far inside the 1e-9 relative the contract asks).
pub fn assert_bitwise_equal<P: Copy + Into<[f64; 2]>>(got: &[[f64; 2]], expected: &[P]) {
    assert_eq!(got.len(), expected.len());
    for (i, (g, e)) in got.iter().zip(expected).enumerate() {
        let e: [f64; 2] = (*e).into();
        assert_eq!(
            (g[0].to_bits(), g[1].to_bits()),
            (e[0].to_bits(), e[1].to_bits()),
            "agent {}: run {g:?} vs Euler {e:?}",
            i + 1
        );
    }
}

/// The setup of the scenario that the scenario flags among `args` make of the defaults, read
/// as the supervisor reads them (its other flags do not change what the plant computes).
pub fn setup_of_flags(args: &[&str]) -> Setup {
    use clap::{Args as _, Command, FromArgMatches as _};
    // Read with the supervisor's own scenario flags; the run's other flags are passed over.
    let command = ScenarioArgs::augment_args(Command::new("run").no_binary_name(true));
    let known: Vec<String> = command
        .get_arguments()
        .filter_map(|a| a.get_long().map(|l| format!("--{l}")))
        .collect();
    let mut scenario_args = Vec::new();
    let mut rest = args.iter();
    while let Some(&arg) = rest.next() {
        if known.iter().any(|k| k == arg) {
            scenario_args.push(arg);
            // Every scenario flag but `--allow-unstable` takes a value.
            if arg != "--allow-unstable" {
                scenario_args.extend(rest.next());
            }
        }
    }
    let matches = command
        .try_get_matches_from(scenario_args)
        .unwrap_or_else(|e| panic!("the test's flags {args:?}: {e}"));
    let flags = ScenarioArgs::from_arg_matches(&matches).expect("the test's flags parse");
    flags.setup().expect("the test's scenario is valid")
}

/// Per agent, the ticks a run's report says it was held still (inclusive ranges).
pub fn held(report: &serde_json::Value) -> Vec<Vec<[u64; 2]>> {
    report["agents"]
        .as_array()
        .expect("the report lists its agents")
        .iter()
        .map(|a| {
            a["held"]
                .as_array()
                .expect("every agent lists its held ticks")
                .iter()
                .map(|r| {
                    let tick = |i: usize| r[i].as_u64().expect("a held range is two ticks");
                    [tick(0), tick(1)]
                })
                .collect()
        })
        .collect()
}

/// The fault log of a run's report (`faults.events`), in the order the faults happened.
pub fn fault_events(report: &serde_json::Value) -> &[serde_json::Value] {
    report["faults"]["events"]
        .as_array()
        .expect("the report has a fault log")
}

/// Forward Euler of `setup` for `steps` ticks with agent `i` held still (u = 0) on the ticks of
/// `held[i]`: the positions a run with these holds ends at, bit for bit.
pub fn euler_with_held(setup: &Setup, held: &[Vec<[u64; 2]>], steps: u64) -> Vec<Vector2<f64>> {
    setup.formation.euler_with(
        &setup.initial,
        setup.scenario.formation.dt,
        steps,
        |k, i| held[i].iter().any(|r| r[0] <= k && k <= r[1]),
    )
}

/// Asserts that a run of the scenario `flags` ended where forward Euler of its law ends after
/// `ticks` ticks with nobody held, bit for bit.
pub fn assert_euler(report: &serde_json::Value, flags: &[&str], ticks: u64) {
    let setup = setup_of_flags(flags);
    let expected = setup
        .formation
        .euler(&setup.initial, setup.scenario.formation.dt, ticks);
    assert_bitwise_equal(&points(&report["final_positions"]), &expected);
}

/// Asserts that a run of the scenario `flags` that the test stopped went undisturbed: its
/// report says it was stopped, logs no fault and holds nobody, and its positions are forward
/// Euler of the law for the ticks it did, bit for bit.
pub fn assert_stopped_undisturbed(report: &serde_json::Value, flags: &[&str]) {
    assert_eq!(report["stopped"], true);
    assert!(fault_events(report).is_empty(), "{}", report["faults"]);
    for h in held(report) {
        assert!(h.is_empty(), "nobody was held: {h:?}");
    }
    let ticks = report["ticks"]
        .as_u64()
        .expect("the report counts its ticks");
    assert_euler(report, flags, ticks);
}

/// Asserts that a run of the scenario `flags` ended where forward Euler of its law ends after
/// `ticks` ticks with each agent held still on the ticks the report says it was held, bit for
/// bit.
pub fn assert_euler_with_held(report: &serde_json::Value, flags: &[&str], ticks: u64) {
    let setup = setup_of_flags(flags);
    let expected = euler_with_held(&setup, &held(report), ticks);
    assert_bitwise_equal(&points(&report["final_positions"]), &expected);
}
