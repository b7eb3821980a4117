//! The example controller drives a real run: one process per agent, each running
//! `displacement-controller`, in lockstep. Its final positions equal forward Euler computed
//! here with the same `step`, bit for bit, and the swarm reaches the polygon.

use controller::euler::{self, Swarm};
use displacement_controller::Displacement;
use e2e::{Namespace, TempDir, assert_bitwise_equal, assert_nothing_left, points, run};
use scenario::Scenario;

const N: usize = 7;
// 150 s of simulated time: on the tree (a path of 7) the slowest mode decays as
// exp(-gain * 2 (1 - cos(pi / 7)) t), below 1e-6 of the start by t = 100 s.
const STEPS: u64 = 3000;

fn scenario(exe: &std::path::Path, neighbours: &str) -> String {
    format!(
        "n = {N}\nsteps = {STEPS}\nseed = 5\nneighbours = \"{neighbours}\"\n\n\
         [controller]\npath = \"{}\"\n\n[controller.params]\ngain = 0.8\nradius = 3\n",
        exe.display()
    )
}

fn check(neighbours: &str) {
    let exe = e2e::bin_dir().join("displacement-controller");
    assert!(exe.is_file(), "{} is built by cargo test", exe.display());
    let text = scenario(&exe, neighbours);
    let dir = TempDir::new("displacement");
    let file = dir.path().join("scenario.toml");
    std::fs::write(&file, &text).expect("the scenario is written");
    let ns = Namespace::unique();
    let done = run(&ns, &["--scenario", file.to_str().expect("a UTF-8 path")]);
    let r = &done.report;
    assert_eq!(
        r["controller"].as_str(),
        Some(format!("exe:{}", exe.display()).as_str())
    );
    assert_eq!(r["neighbours"].as_str(), Some(neighbours));
    assert_eq!(r["ticks"].as_u64(), Some(STEPS));
    assert_eq!(r["timing"]["degraded_ticks"].as_u64(), Some(0), "{r}");
    for a in r["agents"].as_array().expect("agents") {
        let c = &a["controller_us"];
        assert!(c["count"].as_u64().unwrap_or(0) > 0, "{a}");
        assert!(
            c["p50"].as_f64().is_some() && c["max"].as_f64().is_some(),
            "{a}"
        );
    }

    // Forward Euler with the same `step`, in this process.
    let scenario = Scenario::from_toml(&text).expect("the scenario parses");
    let setup = scenario.build().expect("the scenario is valid");
    let hood = scenario.formation.neighbours;
    let swarm = Swarm {
        neighbours: (0..N).map(|i| hood.of(&setup.formation, i)).collect(),
        neighbourhood: hood,
        dt: scenario.formation.dt,
        params: &scenario.run.controller.params,
    };
    let mut controllers = vec![Displacement::default(); N];
    euler::init(&mut controllers, &swarm).expect("the params are right");
    let p0: Vec<[f64; 2]> = setup.initial.iter().map(|p| [p.x, p.y]).collect();
    let expected = euler::euler_with(&mut controllers, &swarm, &p0, STEPS, |_, _| false)
        .expect("the controller gives commands");
    let got = points(&r["final_positions"]);
    assert_eq!(got.len(), N);
    assert_bitwise_equal(&got, &expected);

    // It converged: every offset p_i - d_i is the same.
    let offset = |i: usize| {
        let angle = std::f64::consts::TAU * i as f64 / N as f64;
        [got[i][0] - 3.0 * angle.cos(), got[i][1] - 3.0 * angle.sin()]
    };
    let first = offset(0);
    for i in 1..N {
        let o = offset(i);
        let spread = (o[0] - first[0]).hypot(o[1] - first[1]);
        assert!(spread < 1e-6, "agent {}: offset {o:?} vs {first:?}", i + 1);
    }
    assert_nothing_left(&ns);
}

#[test]
fn a_lockstep_run_on_the_tree_equals_euler_with_the_same_step() {
    check("tree");
}

#[test]
fn a_lockstep_run_reading_all_agents_equals_euler_with_the_same_step() {
    check("all");
}

/// A recorded run of the controller replays bit for bit, and `--resim` asks the controller
/// itself, offline, for every command again: each is the recorded one.
#[test]
fn a_recording_resimulates_with_the_controller_offline() {
    let exe = e2e::bin_dir().join("displacement-controller");
    let text = scenario(&exe, "cycle");
    let dir = TempDir::new("displacement-resim");
    let file = dir.path().join("scenario.toml");
    std::fs::write(&file, &text).expect("the scenario is written");
    let recording = dir.path().join("run.mcap");
    let ns = Namespace::unique();
    let done = run(
        &ns,
        &[
            "--scenario",
            file.to_str().expect("a UTF-8 path"),
            "--steps",
            "200",
            "--record",
            recording.to_str().expect("a UTF-8 path"),
        ],
    );
    assert_eq!(done.report["ticks"].as_u64(), Some(200));
    assert_nothing_left(&ns);
    let out = e2e::supervisor()
        .args(["replay", "--resim", "--json"])
        .arg(&recording)
        .output()
        .expect("replay runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON report");
    assert_eq!(report["verdict"], "match", "{report}");
    assert_eq!(report["commands_checked"].as_u64(), Some(200 * N as u64));
}
