//! Python controllers (`formation_runtime`) in real runs: every agent is a Python process
//! whose `step` the Rust agent calls. A lockstep run equals forward Euler computed in Python
//! with the same `step`, bit for bit; an exception fails the agent, which is restarted; a
//! controller that cannot load stops the run before any process starts; a command that is
//! not 2 finite floats fails the agent, naming what came back.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use e2e::python_controller::python_with_runtime;
use e2e::{
    Namespace, TempDir, assert_bitwise_equal, assert_nothing_left, points, run, run_command,
};
use scenario::Scenario;

const N: usize = 7;
const STEPS: u64 = 400;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .expect("the workspace's root")
}

fn consensus() -> PathBuf {
    workspace().join("examples/python/consensus.py")
}

fn utf8(path: &Path) -> &str {
    path.to_str().expect("a UTF-8 path")
}

/// Writes a controller file `name` into `dir`.
fn controller(dir: &TempDir, name: &str, source: &str) -> PathBuf {
    let path = dir.path().join(name);
    std::fs::write(&path, source).expect("the controller is written");
    path
}

/// The supervisor's exit, stdout and stderr of a run expected to fail.
fn failing_run(ns: &Namespace, args: &[&str]) -> (Output, String) {
    let out = run_command(ns, args)
        .output()
        .expect("the supervisor starts");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    (out, stderr)
}

/// Forward Euler of `file`'s `step` in Python (tests/python/euler_controller.py) over the
/// run `scenario_toml` describes.
fn python_euler(python: &Path, file: &Path, scenario_toml: &str) -> Vec<[f64; 2]> {
    let scenario = Scenario::from_toml(scenario_toml).expect("the scenario parses");
    let setup = scenario.build().expect("the scenario is valid");
    let hood = setup.scenario.formation.neighbours;
    let case = serde_json::json!({
        "p0": setup.initial.iter().map(|p| [p.x, p.y]).collect::<Vec<_>>(),
        "neighbours": (0..setup.formation.n())
            .map(|i| hood.of(&setup.formation, i).iter().map(|j| j + 1).collect::<Vec<_>>())
            .collect::<Vec<_>>(),
        "dt": setup.scenario.formation.dt,
        "steps": setup.scenario.formation.steps,
        "params": serde_json::to_value(&setup.scenario.run.controller.params)
            .expect("the params are JSON"),
    });
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/euler_controller.py");
    let mut child = Command::new(python)
        .arg(&script)
        .arg(file)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python runs");
    {
        use std::io::Write as _;
        let mut stdin = child.stdin.take().expect("its stdin");
        stdin
            .write_all(case.to_string().as_bytes())
            .expect("the case is written");
    }
    let out = child.wait_with_output().expect("python ends");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "Euler in Python failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    points(&serde_json::from_str(stdout.trim()).expect("Euler prints JSON"))
}

fn equals_euler_in_python(neighbours: &str) {
    let python = python_with_runtime();
    let file = consensus();
    let text = format!(
        "n = {N}\nsteps = {STEPS}\nseed = 5\nneighbours = \"{neighbours}\"\n\n\
         [controller]\npath = \"{}\"\n\n[controller.params]\ngain = 0.8\nradius = 3\n",
        file.display()
    );
    let dir = TempDir::new("python-euler");
    let scenario = dir.path().join("scenario.toml");
    std::fs::write(&scenario, &text).expect("the scenario is written");
    let ns = Namespace::unique();
    let done = run(
        &ns,
        &["--scenario", utf8(&scenario), "--python", utf8(&python)],
    );
    let r = &done.report;
    assert_eq!(r["controller"].as_str(), Some("python:consensus.py"), "{r}");
    assert_eq!(r["neighbours"].as_str(), Some(neighbours));
    assert_eq!(r["ticks"].as_u64(), Some(STEPS));
    assert_eq!(r["timing"]["degraded_ticks"].as_u64(), Some(0), "{r}");
    let agents = r["agents"].as_array().expect("agents");
    assert_eq!(agents.len(), N);
    for a in agents {
        assert!(a["controller_us"]["count"].as_u64().unwrap_or(0) > 0, "{a}");
    }

    let expected = python_euler(&python, &file, &text);
    let got = points(&r["final_positions"]);
    assert_eq!(got.len(), N);
    assert_bitwise_equal(&got, &expected);
    assert_nothing_left(&ns);
}

#[test]
fn a_lockstep_run_on_the_tree_equals_euler_in_python_with_the_same_step() {
    equals_euler_in_python("tree");
}

#[test]
fn a_lockstep_run_reading_all_agents_equals_euler_in_python_with_the_same_step() {
    equals_euler_in_python("all");
}

#[test]
fn a_controller_that_raises_once_is_restarted_and_the_run_completes() {
    let python = python_with_runtime();
    let dir = TempDir::new("python-raises-once");
    let marker = dir.path().join("raised");
    let file = controller(
        &dir,
        "once.py",
        &format!(
            "import os\nimport formation_runtime as fr\n\n\
             MARKER = {marker:?}\n\n\
             def step(obs):\n\
             \x20   if obs.id == 3 and obs.tick >= 50 and not os.path.exists(MARKER):\n\
             \x20       open(MARKER, 'w').close()\n\
             \x20       raise RuntimeError('agent 3 trips once')\n\
             \x20   return -0.5 * obs.position\n\n\
             if __name__ == '__main__':\n\
             \x20   fr.serve(step)\n",
            marker = utf8(&marker)
        ),
    );
    let ns = Namespace::unique();
    let done = run(
        &ns,
        &[
            "--n",
            "5",
            "--steps",
            "300",
            "--controller",
            utf8(&file),
            "--python",
            utf8(&python),
        ],
    );
    let r = &done.report;
    assert!(marker.exists(), "the controller never raised");
    assert!(r["faults"]["restarted"].as_u64() >= Some(1), "{r}");
    assert_eq!(r["ticks"].as_u64(), Some(300), "{r}");
    let stderr = done.stderr();
    assert!(
        stderr.contains("error: agent 3: controller raised at tick")
            && stderr.contains("RuntimeError: agent 3 trips once"),
        "{stderr}"
    );
    assert_nothing_left(&ns);
}

#[test]
fn a_controller_that_always_raises_ends_the_run_once_its_restarts_are_spent() {
    let python = python_with_runtime();
    let dir = TempDir::new("python-raises");
    let file = controller(
        &dir,
        "always.py",
        "import formation_runtime as fr\n\n\
         def step(obs):\n\
         \x20   if obs.id == 2 and obs.tick >= 5:\n\
         \x20       raise ValueError('the gain went negative')\n\
         \x20   return (0.0, 0.0)\n\n\
         if __name__ == '__main__':\n\
         \x20   fr.serve(step)\n",
    );
    let ns = Namespace::unique();
    let (out, stderr) = failing_run(
        &ns,
        &[
            "--n",
            "4",
            "--steps",
            "3000",
            "--max-restarts",
            "2",
            "--controller",
            utf8(&file),
            "--python",
            utf8(&python),
        ],
    );
    assert!(
        !out.status.success(),
        "the run succeeded:\n{}\n{stderr}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(
        stderr.contains("error: agent 2: controller raised at tick")
            && stderr.contains("Traceback (most recent call last):")
            && stderr.contains("ValueError: the gain went negative"),
        "{stderr}"
    );
    // The summary, the run's last words, says it again.
    let summary = stderr
        .rsplit_once("agent 2: its controller failed and it is not restarted again")
        .map(|(_, summary)| summary)
        .unwrap_or_else(|| panic!("no summary of the failure in:\n{stderr}"));
    assert!(
        summary.contains("controller raised at tick")
            && summary.contains("Traceback (most recent call last):")
            && summary.contains("ValueError: the gain went negative"),
        "the summary has no traceback:\n{stderr}"
    );
    assert_nothing_left(&ns);
}

/// A run of `controller` under `python` that must stop before any process starts (exit 2),
/// its stderr saying each of `reasons`.
fn refused(controller: &Path, python: &str, reasons: &[&str]) {
    let ns = Namespace::unique();
    let (out, stderr) = failing_run(
        &ns,
        &[
            "--n",
            "3",
            "--controller",
            utf8(controller),
            "--python",
            python,
        ],
    );
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    for reason in reasons {
        assert!(stderr.contains(reason), "no `{reason}` in:\n{stderr}");
    }
    assert!(!stderr.contains("error: agent"), "an agent ran:\n{stderr}");
    assert_nothing_left(&ns);
}

#[test]
fn a_controller_with_a_syntax_error_stops_the_run_before_it_starts() {
    let python = python_with_runtime();
    let dir = TempDir::new("python-syntax");
    let file = controller(
        &dir,
        "broken.py",
        "import formation_runtime as fr\n\ndef step(obs)\n    return (0.0, 0.0)\n",
    );
    refused(
        &file,
        utf8(&python),
        &["does not load", "broken.py", "SyntaxError"],
    );
}

#[test]
fn a_python_without_formation_runtime_stops_the_run_before_it_starts() {
    let dir = TempDir::new("python-bare");
    let venv = dir.path().join("venv");
    let made = Command::new("python3")
        .args(["-m", "venv", "--without-pip"])
        .arg(&venv)
        .output()
        .expect("python3 runs");
    assert!(
        made.status.success(),
        "python3 -m venv: {}",
        String::from_utf8_lossy(&made.stderr)
    );
    refused(
        &consensus(),
        utf8(&venv.join("bin/python")),
        &["has no module formation_runtime", "pip install ./python"],
    );
}

#[test]
fn a_python_that_does_not_exist_stops_the_run_before_it_starts() {
    refused(
        &consensus(),
        "/nonexistent/python",
        &["--python `/nonexistent/python` cannot be run"],
    );
}

#[test]
fn a_command_that_is_not_two_finite_floats_fails_its_agent_naming_it() {
    let python = python_with_runtime();
    let dir = TempDir::new("python-bad-command");
    let file = controller(
        &dir,
        "bad.py",
        &format!(
            "import pathlib\nimport numpy as np\nimport formation_runtime as fr\n\n\
             BAD = {{1: [1.0], 2: (float('nan'), 0), 3: np.zeros((2, 1)), 4: 'ab'}}\n\
             DIR = pathlib.Path({dir:?})\n\n\
             def step(obs):\n\
             \x20   once = DIR / f'failed-{{obs.id}}'\n\
             \x20   if obs.tick >= 20 * obs.id and obs.id in BAD and not once.exists():\n\
             \x20       once.touch()\n\
             \x20       return BAD[obs.id]\n\
             \x20   return (0.0, 0.0)\n\n\
             if __name__ == '__main__':\n\
             \x20   fr.serve(step)\n",
            dir = utf8(dir.path())
        ),
    );
    // One agent at a time: the lines of agents failing together may interleave on stderr.
    // Each fails once, is restarted, and the run completes.
    let ns = Namespace::unique();
    let (out, stderr) = failing_run(
        &ns,
        &[
            "--n",
            "5",
            "--steps",
            "400",
            "--controller",
            utf8(&file),
            "--python",
            utf8(&python),
        ],
    );
    for (agent, shown) in [
        (1, "[1.0]"),
        (2, "(nan, 0)"),
        (3, "array([[0.], [0.]])"),
        (4, "'ab'"),
    ] {
        let line = format!(
            "error: agent {agent}: controller failed at tick {}: returned {shown}, not 2 \
             finite floats",
            20 * agent
        );
        assert!(stderr.contains(&line), "no `{line}` in:\n{stderr}");
    }
    assert!(out.status.success(), "{stderr}");
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).expect("a JSON report");
    assert_eq!(r["faults"]["restarted"].as_u64(), Some(4), "{r}");
    assert!(!stderr.contains("error: agent 5"), "{stderr}");
    assert_nothing_left(&ns);
}

#[test]
fn an_init_that_raises_fails_its_agent_with_the_traceback() {
    let python = python_with_runtime();
    let dir = TempDir::new("python-init");
    let file = controller(
        &dir,
        "init.py",
        "import sys\nimport formation_runtime as fr\n\n\
         class Law:\n\
         \x20   def init(self, params):\n\
         \x20       if sys.argv[sys.argv.index('--id') + 1] == '1':\n\
         \x20           self.gain = params['gain']\n\n\
         \x20   def step(self, obs):\n\
         \x20       return (0.0, 0.0)\n\n\
         if __name__ == '__main__':\n\
         \x20   fr.serve(Law())\n",
    );
    // Agent 1 alone: the lines of agents failing together may interleave on stderr.
    let ns = Namespace::unique();
    let (_, stderr) = failing_run(
        &ns,
        &[
            "--n",
            "3",
            "--steps",
            "20",
            "--restart",
            "never",
            "--controller",
            utf8(&file),
            "--python",
            utf8(&python),
        ],
    );
    assert!(
        stderr.contains("error: agent 1: controller raised at init:")
            && stderr.contains("in init")
            && stderr.contains("KeyError: 'gain'"),
        "{stderr}"
    );
    assert!(!stderr.contains("error: agent 2"), "{stderr}");
    assert_nothing_left(&ns);
}

#[test]
fn init_gets_the_params_as_a_dict_and_step_sees_the_observation() {
    let python = python_with_runtime();
    let dir = TempDir::new("python-params");
    let seen = dir.path().join("seen");
    let file = controller(
        &dir,
        "params.py",
        &format!(
            "import json\nimport numpy as np\nimport formation_runtime as fr\n\n\
             SEEN = {seen:?}\n\n\
             class Law:\n\
             \x20   def init(self, params):\n\
             \x20       self.params = params\n\n\
             \x20   def step(self, obs):\n\
             \x20       if obs.tick == 3 and obs.id == 2:\n\
             \x20           assert obs.params is self.params\n\
             \x20           assert obs.position.dtype == np.float64 and obs.position.shape == (2,)\n\
             \x20           assert obs.neighbours.dtype == np.float64\n\
             \x20           with open(SEEN, 'w') as f:\n\
             \x20               json.dump({{'params': obs.params, 'ids': list(obs.neighbour_ids),\n\
             \x20                          'shape': list(obs.neighbours.shape), 'n': obs.n,\n\
             \x20                          'dt': obs.dt, 't': obs.t,\n\
             \x20                          'type': type(obs).__name__}}, f)\n\
             \x20       return [0.0, 0.0]\n\n\
             if __name__ == '__main__':\n\
             \x20   fr.serve(Law())\n",
            seen = utf8(&seen)
        ),
    );
    let scenario = dir.path().join("scenario.toml");
    std::fs::write(
        &scenario,
        format!(
            "n = 4\nsteps = 10\ndt = 0.5\nneighbours = \"cycle\"\n\n[controller]\npath = \"{}\"\n\n\
             [controller.params]\ngain = 2\nname = \"ring\"\non = true\n\
             at = 1979-05-27T07:32:00Z\nlist = [1, 2.5]\n[controller.params.inner]\nk = [[1], []]\n",
            file.display()
        ),
    )
    .expect("the scenario is written");
    let ns = Namespace::unique();
    run(
        &ns,
        &["--scenario", utf8(&scenario), "--python", utf8(&python)],
    );
    let seen: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&seen).expect("step wrote what it saw"))
            .expect("JSON");
    assert_eq!(
        seen,
        serde_json::json!({
            "params": {"gain": 2, "name": "ring", "on": true, "at": "1979-05-27T07:32:00Z",
                       "list": [1, 2.5], "inner": {"k": [[1], []]}},
            "ids": [1, 3], "shape": [2, 2], "n": 4, "dt": 0.5, "t": 1.5, "type": "Observation",
        })
    );
    assert_nothing_left(&ns);
}
