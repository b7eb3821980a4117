//! The live view (`--live`): a run, and a recording replayed, served over the Foxglove
//! WebSocket protocol to a client this project did not write (the `websockets` package), with
//! the recording's channels and its very bytes; a client that reads nothing changes nothing.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use e2e::recording::python;
use e2e::{Namespace, Running, TempDir, free_port, leftovers, points, supervisor};

/// The client, started: it connects (retrying until the server listens), subscribes to every
/// channel and writes what it received to `out` once the server closes.
struct Client {
    child: Child,
    out: PathBuf,
}

impl Client {
    fn start(port: u16, out: &Path, stall_s: Option<f64>) -> Self {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/live_client.py");
        let mut c = Command::new(python());
        c.arg(script).arg(format!("ws://127.0.0.1:{port}")).arg(out);
        if let Some(s) = stall_s {
            c.args(["--stall", &s.to_string()]);
        }
        let child = c.stderr(Stdio::piped()).spawn().expect("the client starts");
        Self {
            child,
            out: out.to_path_buf(),
        }
    }

    /// What it received, once it has ended.
    fn received(self) -> serde_json::Value {
        let out = self.child.wait_with_output().expect("the client is reaped");
        assert!(
            out.status.success(),
            "the client failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = std::fs::read_to_string(&self.out).expect("the client's file");
        serde_json::from_str(&text).expect("the client writes JSON")
    }

    /// Ends it (it is this test's child, not reaped yet: its pid is its own).
    fn kill(mut self) {
        self.child.kill().ok();
        self.child.wait().ok();
    }
}

/// A channel as (topic, schema name, message encoding, schema encoding).
type ChannelKey = [String; 4];
/// `/replay/step` messages: their ticks and bytes.
type Steps = Vec<(u64, Vec<u8>)>;

/// The recording's channels, and its `/replay/step` messages' bytes by tick.
fn recorded(path: &Path) -> (Vec<ChannelKey>, Steps) {
    let bytes = std::fs::read(path).expect("the recording");
    let summary = mcap::Summary::read(&bytes)
        .expect("a summary")
        .expect("a summary");
    let mut channels: Vec<ChannelKey> = summary
        .channels
        .values()
        .map(|c| {
            let schema = c.schema.as_ref().expect("a schema");
            [
                c.topic.clone(),
                schema.name.clone(),
                c.message_encoding.clone(),
                schema.encoding.clone(),
            ]
        })
        .collect();
    channels.sort();
    let steps = mcap::MessageStream::new(&bytes)
        .expect("messages")
        .map(|m| m.expect("a whole message"))
        .filter(|m| m.channel.topic == "/replay/step")
        .map(|m| (u64::from(m.sequence), m.data.to_vec()))
        .collect();
    (channels, steps)
}

/// The channels the client was advertised, as [`recorded`] gives them.
fn advertised(received: &serde_json::Value) -> Vec<ChannelKey> {
    let mut channels: Vec<ChannelKey> = received["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .map(|c| {
            ["topic", "schemaName", "encoding", "schemaEncoding"]
                .map(|k| c[k].as_str().expect("a string").to_string())
        })
        .collect();
    channels.sort();
    channels
}

fn unhex(text: &str) -> Vec<u8> {
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).expect("hex"))
        .collect()
}

/// The `/replay/step` messages the client received, with their ticks, in order.
fn steps_received(received: &serde_json::Value) -> Steps {
    received["messages"]
        .as_array()
        .expect("messages")
        .iter()
        .filter(|m| m["topic"] == "/replay/step")
        .map(|m| {
            let data = unhex(m["data"].as_str().expect("data"));
            let step: serde_json::Value = serde_json::from_slice(&data).expect("a JSON step");
            (step["tick"].as_u64().expect("a tick"), data)
        })
        .collect()
}

#[test]
fn a_realtime_run_is_watched_live_with_the_recording_s_channels_and_bytes() {
    let dir = TempDir::new("live-run");
    let file = dir.path().join("run.mcap");
    let port = free_port();
    let ns = Namespace::unique();
    let live = format!("127.0.0.1:{port}");
    let recorded_live = ["--record", file.to_str().unwrap(), "--live", &live];
    let run = Running::start(
        &ns,
        &[&e2e::realtime("6", "100", "300")[..], &recorded_live].concat(),
    );
    let client = Client::start(port, &dir.path().join("client.json"), None);
    let done = run.wait();
    let received = client.received();
    assert_eq!(done.report["ticks"].as_u64(), Some(300));
    assert_eq!(received["subprotocol"], "foxglove.sdk.v1");
    let (channels, recorded_steps) = recorded(&file);
    assert_eq!(channels.len(), 7);
    assert_eq!(advertised(&received), channels);
    let steps = steps_received(&received);
    assert!(steps.len() >= 50, "{} steps received", steps.len());
    let first = steps[0].0;
    for (k, (tick, data)) in steps.iter().enumerate() {
        assert_eq!(*tick, first + k as u64, "consecutive ticks");
        let (_, in_file) = recorded_steps
            .iter()
            .find(|(t, _)| t == tick)
            .expect("the tick is in the recording");
        assert_eq!(data, in_file, "tick {tick}: the bytes of the recording");
    }
    let live = &done.report["live"];
    assert_eq!(live["clients"].as_u64(), Some(1), "{live}");
    assert_eq!(live["dropped"].as_u64(), Some(0), "{live}");
    assert_eq!(
        live["sent"].as_u64(),
        Some(received["messages"].as_array().unwrap().len() as u64),
        "{live}"
    );
    assert_eq!(live["address"], format!("127.0.0.1:{port}"));
    assert_eq!(leftovers(&ns), Vec::<PathBuf>::new());
}

#[test]
fn a_recording_replayed_live_gives_every_step_in_order() {
    let dir = TempDir::new("live-replay");
    let file = dir.path().join("run.mcap");
    let ns = Namespace::unique();
    e2e::run(
        &ns,
        &[
            "--n",
            "5",
            "--steps",
            "400",
            "--kill",
            "2@100",
            "--record",
            file.to_str().unwrap(),
        ],
    );
    let port = free_port();
    let replay = supervisor()
        .args(["replay", file.to_str().unwrap(), "--json", "--speed", "20"])
        .arg("--live")
        .arg(format!("127.0.0.1:{port}"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("replay starts");
    let client = Client::start(port, &dir.path().join("client.json"), None);
    let out = replay.wait_with_output().expect("replay is reaped");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let served: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let received = client.received();
    let (channels, recorded_steps) = recorded(&file);
    assert_eq!(advertised(&received), channels);
    let steps = steps_received(&received);
    assert_eq!(steps, recorded_steps, "every step, in the file's order");
    assert_eq!(served["live"]["dropped"].as_u64(), Some(0), "{served}");
    assert_eq!(
        served["messages"].as_u64(),
        Some(received["messages"].as_array().unwrap().len() as u64)
    );
}

#[test]
fn a_client_that_never_reads_changes_neither_the_ticks_nor_the_positions() {
    let steps = 30_000;
    let scenario = scenario::Scenario::from_toml(&format!("n = 6\nsteps = {steps}\n")).unwrap();
    let setup = scenario.build().unwrap();
    let expected = setup
        .formation
        .euler(&setup.initial, scenario.formation.dt, steps);
    let dir = TempDir::new("live-stall");
    let port = free_port();
    let ns = Namespace::unique();
    // The client is up before the run starts, so that it is subscribed while the run goes.
    let client = Client::start(port, &dir.path().join("client.json"), Some(120.0));
    let run = Running::start(
        &ns,
        &[
            "--n",
            "6",
            "--steps",
            &steps.to_string(),
            "--live",
            &format!("127.0.0.1:{port}"),
        ],
    );
    let done = run.wait();
    client.kill();
    let r = &done.report;
    assert_eq!(r["ticks"].as_u64(), Some(steps));
    assert_eq!(r["timing"]["degraded_ticks"].as_u64(), Some(0), "{r}");
    e2e::assert_bitwise_equal(&points(&r["final_positions"]), &expected);
    assert_eq!(r["live"]["clients"].as_u64(), Some(1), "{}", r["live"]);
    assert_eq!(leftovers(&ns), Vec::<PathBuf>::new());
}

#[test]
fn a_port_in_use_is_refused_before_any_process_starts() {
    let taken = TcpListener::bind("127.0.0.1:0").expect("a port");
    let port = taken.local_addr().unwrap().port();
    let ns = Namespace::unique();
    let out = e2e::run_command(&ns, &["--live", &format!("127.0.0.1:{port}")])
        .output()
        .expect("the supervisor runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains(&format!("127.0.0.1:{port}")), "{stderr}");
    assert!(stderr.contains("in use"), "{stderr}");
    assert_eq!(leftovers(&ns), Vec::<PathBuf>::new());
    for bad in ["nowhere", "127.0.0.1:99999"] {
        let out = e2e::run_command(&ns, &["--live", bad])
            .output()
            .expect("the supervisor runs");
        assert_eq!(out.status.code(), Some(2), "--live {bad}");
    }
}

#[test]
fn the_live_view_goes_on_through_an_agent_killed_and_a_plant_restarted() {
    let dir = TempDir::new("live-faults");
    let file = dir.path().join("run.mcap");
    let port = free_port();
    let ns = Namespace::unique();
    let client = Client::start(port, &dir.path().join("client.json"), None);
    let live = format!("127.0.0.1:{port}");
    let faults = ["--kill", "2@100", "--kill-plant", "200"];
    let recorded_live = ["--record", file.to_str().unwrap(), "--live", &live];
    let run = Running::start(
        &ns,
        &[
            &e2e::realtime("6", "100", "400")[..],
            &faults,
            &recorded_live,
        ]
        .concat(),
    );
    let done = run.wait();
    let received = client.received();
    assert_eq!(done.report["faults"]["plant_restarts"].as_u64(), Some(1));
    let bytes = std::fs::read(&file).unwrap();
    let in_file: Vec<Vec<u8>> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "/replay/step")
        .map(|m| m.data.to_vec())
        .collect();
    let mut epochs = std::collections::BTreeSet::new();
    for (tick, data) in steps_received(&received) {
        let step: serde_json::Value = serde_json::from_slice(&data).unwrap();
        epochs.insert(step["epoch"].as_u64().unwrap());
        assert!(
            in_file.contains(&data),
            "tick {tick}: a step of the recording"
        );
    }
    assert_eq!(
        epochs.into_iter().collect::<Vec<_>>(),
        [0, 1],
        "both plants' steps"
    );
    let events: Vec<&serde_json::Value> = received["messages"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|m| m["topic"] == "/supervisor/events")
        .collect();
    assert!(
        events.len() >= 2,
        "the kill and the plant's restart are logged live"
    );
    assert_eq!(leftovers(&ns), Vec::<PathBuf>::new());
}
