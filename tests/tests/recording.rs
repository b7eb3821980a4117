//! `run --record FILE.mcap` and `supervisor replay`: recordings of runs with faults, read by
//! the Python `mcap` library (CRC checks on) and checked against the run's report, and replayed
//! bit for bit; a truncated, a gapped and a tampered copy are refused as they must be.

use std::path::{Path, PathBuf};
use std::process::Output;

use e2e::recording::{python_check, rewrite, step_ticks};
use e2e::{
    Namespace, TempDir, bin_dir, leftovers, parse_report, points, run_command_at, supervisor,
};
use serde_json::Value;

/// Records a run of `args` (timeouts included) to `dir/run.mcap`; returns the file, the
/// report and the report's file.
fn record(dir: &Path, args: &[&str]) -> (PathBuf, Value, PathBuf) {
    let (file, report, report_file, _) = record_in(&Namespace::unique(), dir, args);
    (file, report, report_file)
}

/// [`record`] in namespace `ns`; also returns what the run wrote on stderr.
fn record_in(ns: &Namespace, dir: &Path, args: &[&str]) -> (PathBuf, Value, PathBuf, String) {
    let file = dir.join("run.mcap");
    let mut all = vec!["--record", file.to_str().unwrap()];
    all.extend_from_slice(args);
    let done = parse_report(
        run_command_at(&bin_dir().join("supervisor"), Some(ns), &all)
            .output()
            .unwrap(),
    );
    assert_eq!(leftovers(ns), Vec::<PathBuf>::new());
    let report_file = dir.join("report.json");
    std::fs::write(&report_file, done.report.to_string()).unwrap();
    let stderr = done.stderr();
    (file, done.report, report_file, stderr)
}

/// Records a run of `args`, whose plant is killed once, in the default zstd chunks, and has
/// Python read it against the report; returns the file, the report and Python's summary.
fn record_with_a_plant_restart(dir: &Path, args: &[&str]) -> (PathBuf, Value, Value) {
    let (file, report, report_file) = record(dir, args);
    assert_eq!(
        report["faults"]["plant_restarts"].as_u64(),
        Some(1),
        "{report}"
    );
    let summary = python_check(&file, &report_file);
    assert_eq!(
        summary["compression"],
        serde_json::json!(["zstd"]),
        "zstd chunks by default: {summary}"
    );
    (file, report, summary)
}

fn replay(args: &[&str]) -> Output {
    supervisor().arg("replay").args(args).output().unwrap()
}

fn replay_json(file: &Path, extra: &[&str]) -> (i32, Value) {
    let mut args = vec![file.to_str().unwrap(), "--json"];
    args.extend_from_slice(extra);
    let out = replay(&args);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let report: Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("replay --json printed no JSON ({e}): {stdout}"));
    (out.status.code().unwrap(), report)
}

fn assert_replays(file: &Path, report: &Value) {
    for extra in [&[][..], &["--resim"][..]] {
        let (code, r) = replay_json(file, extra);
        assert_eq!(
            (code, &r["verdict"]),
            (0, &Value::from("match")),
            "{extra:?}: {r}"
        );
        assert_eq!(
            points(&r["final_positions"])
                .iter()
                .flatten()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>(),
            points(&report["final_positions"])
                .iter()
                .flatten()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>(),
            "the replay ends where the run did"
        );
        assert!(r["scenes_checked"].as_u64().unwrap() > 0, "{r}");
    }
}

#[test]
fn a_lockstep_run_with_kills_a_hang_and_a_plant_kill_is_read_by_python_and_replays_bit_for_bit() {
    let dir = TempDir::new("rec-lockstep");
    let args = [
        "--steps",
        "400",
        "--log-every",
        "7",
        "--kill",
        "2@50",
        "--hang",
        "3@90",
        "--kill-plant",
        "200",
        "--agent-timeout-ms",
        "1500",
        "--startup-timeout-ms",
        "60000",
    ];
    let (file, report, summary) = record_with_a_plant_restart(dir.path(), &args);
    assert_eq!(summary["epochs"], serde_json::json!([0, 1]), "{summary}");
    // Lockstep: the plant is killed while it waits at tick 200, so no tick is run twice.
    assert_eq!(summary["repeated"].as_u64(), Some(0), "{summary}");
    assert_eq!(summary["steps"].as_u64(), Some(400));
    let keyframes = summary["keyframes"].as_array().unwrap();
    assert!(
        keyframes.contains(&serde_json::json!([200, 1])),
        "{summary}"
    );
    assert!(
        summary["counts"]["/supervisor/events"].as_u64().unwrap() >= 4,
        "{summary}"
    );
    assert_replays(&file, &report);
}

/// lz4 chunks, asked for by the scenario's key.
#[test]
fn a_realtime_run_is_read_by_python_and_replays_bit_for_bit() {
    let dir = TempDir::new("rec-realtime");
    let scenario = dir.path().join("lz4.toml");
    std::fs::write(&scenario, "record_compression = \"lz4\"\n").unwrap();
    let args = [
        "--scenario",
        scenario.to_str().unwrap(),
        "--mode",
        "realtime",
        "--rate-hz",
        "500",
        "--steps",
        "500",
        "--agent-timeout-ms",
        "60000",
        "--startup-timeout-ms",
        "60000",
    ];
    let (file, report, report_file) = record(dir.path(), &args);
    let summary = python_check(&file, &report_file);
    assert_eq!(
        summary["compression"],
        serde_json::json!(["lz4"]),
        "{summary}"
    );
    assert_eq!(summary["epochs"], serde_json::json!([0]));
    assert_eq!(summary["steps"].as_u64(), Some(500));
    assert_replays(&file, &report);
}

/// The steps go to each plant's step log in shared memory; a plant that cannot make its log
/// sends them as samples instead. Here the first plant's log is blocked (its file's temporary
/// name is taken by a directory) and its successor's is not: the recording holds every step,
/// from either way, and replays bit for bit. Its chunks are uncompressed (`--record-compression
/// none`).
#[test]
fn a_plant_without_a_step_log_sends_its_steps_as_samples_and_the_recording_is_whole() {
    let dir = TempDir::new("rec-no-log");
    let ns = Namespace::unique();
    let blocked = wire::step_log::path(&ns, 0).with_extension("making");
    std::fs::create_dir(&blocked).unwrap();
    let args = [
        "--steps",
        "300",
        "--kill-plant",
        "120",
        "--agent-timeout-ms",
        "60000",
        "--startup-timeout-ms",
        "60000",
        "--record-compression",
        "none",
    ];
    let (file, report, report_file, stderr) = record_in(&ns, dir.path(), &args);
    assert_eq!(
        stderr.matches("no step log").count(),
        1,
        "the first plant, and only it, sends samples:\n{stderr}"
    );
    assert!(
        !blocked.exists(),
        "the run's files are removed, the blocking one too"
    );
    assert_eq!(report["faults"]["plant_restarts"].as_u64(), Some(1));
    let summary = python_check(&file, &report_file);
    assert_eq!(summary["compression"], serde_json::json!([""]), "{summary}");
    assert_eq!(summary["epochs"], serde_json::json!([0, 1]), "{summary}");
    assert_eq!(summary["steps"].as_u64(), Some(300), "{summary}");
    assert_replays(&file, &report);
}

/// The fault scenario of docs/recording.md, recorded with the default compression (zstd): the
/// Python reader (CRCs on) and `supervisor replay` (exit 0) read it whole.
#[test]
fn the_readme_s_fault_scenario_in_zstd_is_read_by_python_and_replays() {
    let dir = TempDir::new("rec-readme-zstd");
    let args = [
        "--steps",
        "2000",
        "--kill",
        "2@300",
        "--hang",
        "3@600",
        "--kill-plant",
        "900",
        "--agent-timeout-ms",
        "500",
        "--startup-timeout-ms",
        "60000",
    ];
    let (file, report, summary) = record_with_a_plant_restart(dir.path(), &args);
    assert_eq!(summary["steps"].as_u64(), Some(2000), "{summary}");
    let out = replay(&[file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stdout(&out));
    assert_replays(&file, &report);
}

#[test]
fn an_unknown_compression_exits_2_naming_the_ones_there_are() {
    let dir = TempDir::new("rec-bad-compression");
    let file = dir.path().join("run.mcap");
    let out = supervisor()
        .args(["run", "--record", file.to_str().unwrap()])
        .args(["--record-compression", "lz5"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("possible values: zstd, lz4, none"),
        "{stderr}"
    );
    assert!(!file.exists(), "nothing is written");
}

/// A short lockstep recording for the replay's own tests.
fn small_recording(dir: &Path) -> (PathBuf, Value) {
    let (file, report, _) = record(
        dir,
        &[
            "--steps",
            "120",
            "--log-every",
            "5",
            "--kill",
            "4@30",
            "--agent-timeout-ms",
            "60000",
            "--startup-timeout-ms",
            "60000",
        ],
    );
    (file, report)
}

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn replay_refuses_a_truncated_a_gapped_and_a_foreign_file_with_exit_2_naming_the_missing_tick() {
    let dir = TempDir::new("rec-incomplete");
    let (file, _) = small_recording(dir.path());
    // Truncated: the ticks whose steps survive are replayed, the first lost one is named.
    let bytes = std::fs::read(&file).unwrap();
    let cut = dir.path().join("cut.mcap");
    // Where the chunks fall depends on the run: cut until some steps are kept and some lost.
    let first_lost = (1..20)
        .find_map(|tenths| {
            std::fs::write(&cut, &bytes[..bytes.len() * (20 - tenths) / 20]).unwrap();
            let kept: Vec<u64> = step_ticks(&cut).iter().map(|(t, _)| *t).collect();
            let first_lost = (0..).find(|t| !kept.contains(t)).unwrap();
            (0 < first_lost && first_lost < 120).then_some(first_lost)
        })
        .expect("a cut that keeps some steps and loses some");
    let (code, r) = replay_json(&cut, &[]);
    assert_eq!(code, 2, "{r}");
    assert_eq!(r["verdict"], "incomplete");
    assert_eq!(r["first_missing_tick"].as_u64(), Some(first_lost), "{r}");
    let out = replay(&[cut.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stdout(&out).contains(&format!("first missing tick is {first_lost}")),
        "{}",
        stdout(&out)
    );
    // A whole file with one step dropped: never interpolated.
    let gapped = dir.path().join("gapped.mcap");
    rewrite(&file, &gapped, |topic, data| {
        let tick = serde_json::from_slice::<Value>(data).ok()?["tick"].as_u64();
        (topic != "/replay/step" || tick != Some(40)).then(|| data.to_vec())
    });
    let (code, r) = replay_json(&gapped, &[]);
    assert_eq!(
        (code, r["first_missing_tick"].as_u64()),
        (2, Some(40)),
        "{r}"
    );
    // Not a recording at all.
    let other = dir.path().join("other.mcap");
    std::fs::write(&other, b"{\"kind\":\"header\"}\n").unwrap();
    let out = replay(&[other.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a recording"));
}

/// A copy of `file` whose first used command of tick `tick` (agent 1's `u_x` if used) has
/// `mask` XORed into its bits.
fn tampered(file: &Path, out: &Path, tick: u64, mask: u64) -> usize {
    let mut agent = 0;
    rewrite(file, out, |topic, data| {
        let mut v: Value = serde_json::from_slice(data).unwrap();
        if topic == "/replay/step" && v["tick"].as_u64() == Some(tick) {
            let agents = v["agents"].as_array_mut().unwrap();
            let a = agents.iter_mut().find(|a| a["status"] == "used").unwrap();
            agent = a["id"].as_u64().unwrap() as usize;
            let x = a["u"][0].as_f64().unwrap();
            a["u"][0] = Value::from(f64::from_bits(x.to_bits() ^ mask));
            return Some(serde_json::to_vec(&v).unwrap());
        }
        Some(data.to_vec())
    });
    agent
}

#[test]
fn replay_exits_1_on_a_changed_command_and_resim_names_its_tick_agent_and_ulps() {
    let dir = TempDir::new("rec-tamper");
    let (file, _) = small_recording(dir.path());
    let (code, r) = replay_json(&file, &["--resim"]);
    assert_eq!((code, &r["verdict"]), (0, &Value::from("match")), "{r}");
    // A bit of the mantissa changed: the positions after it differ from the recorded ones.
    let bad = dir.path().join("bad.mcap");
    let agent = tampered(&file, &bad, 12, 1 << 40);
    let (code, r) = replay_json(&bad, &[]);
    assert_eq!((code, &r["verdict"]), (1, &Value::from("mismatch")), "{r}");
    assert!(r["tick"].as_u64().unwrap() > 12, "{r}");
    assert_eq!(r["agent"].as_u64(), Some(agent as u64), "{r}");
    // The lowest bit: p + dt u may round it away, the law does not.
    let low = dir.path().join("low.mcap");
    let agent = tampered(&file, &low, 12, 1);
    let (code, r) = replay_json(&low, &["--resim"]);
    assert_eq!((code, &r["what"]), (1, &Value::from("command")), "{r}");
    assert_eq!(r["tick"].as_u64(), Some(12), "{r}");
    assert_eq!(r["agent"].as_u64(), Some(agent as u64), "{r}");
    assert_eq!(r["ulps"].as_u64(), Some(1), "{r}");
}

#[test]
fn replay_agent_dumps_one_agent_s_inputs_and_its_law_s_commands() {
    let dir = TempDir::new("rec-agent");
    let (file, _) = small_recording(dir.path());
    let json = dir.path().join("agent.json");
    let out = replay(&[
        file.to_str().unwrap(),
        "--agent",
        "4",
        "--from",
        "25",
        "--to",
        "45",
        "--dump",
        json.to_str().unwrap(),
    ]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(rows.len(), 21);
    assert_eq!(rows[0]["tick"].as_u64(), Some(25));
    // Killed at tick 30: held from there until its new incarnation answers.
    assert_eq!(rows[4]["status"], "used");
    assert_ne!(rows[5]["status"], "used", "{}", rows[5]);
    for row in &rows {
        if row["status"] == "used" {
            assert_eq!(row["ulps"], serde_json::json!([0, 0]), "{row}");
            assert_eq!(row["u"], row["law"], "{row}");
        } else {
            assert_eq!(row["u"], serde_json::json!([0.0, 0.0]), "{row}");
        }
        assert_eq!(
            row["neighbors"].as_array().unwrap().len().clamp(1, 2),
            row["neighbors"].as_array().unwrap().len()
        );
    }
    let csv = dir.path().join("agent.csv");
    let out = replay(&[
        file.to_str().unwrap(),
        "--agent",
        "4",
        "--dump",
        csv.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(0));
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert!(
        lines
            .next()
            .unwrap()
            .starts_with("tick,epoch,status,answered_tick")
    );
    assert_eq!(lines.count(), 120, "one row per tick");
    // A bad agent is refused.
    let out = replay(&[file.to_str().unwrap(), "--agent", "7"]);
    assert_eq!(out.status.code(), Some(2));
    // `plot` reads a recording as it reads a trajectory log.
    let svg = dir.path().join("run.svg");
    let out = supervisor()
        .args([
            "plot",
            file.to_str().unwrap(),
            "--out",
            svg.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let picture = std::fs::read_to_string(&svg).unwrap();
    assert!(
        picture.starts_with("<svg") && picture.contains("C6v formation"),
        "{}",
        &picture[..200.min(picture.len())]
    );
}

#[test]
fn a_run_stopped_with_ctrl_c_leaves_a_whole_recording_that_replays_to_its_last_tick() {
    use std::process::Stdio;
    let dir = TempDir::new("rec-ctrlc");
    let file = dir.path().join("run.mcap");
    let ns = Namespace::unique();
    let child = e2e::run_command(
        &ns,
        &[
            "--n",
            "6",
            "--steps",
            "1000000000",
            "--record",
            file.to_str().unwrap(),
        ],
    )
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let mut guard = e2e::KillOnPanic::new(child.id(), &ns);
    e2e::wait_for_children(child.id(), 6);
    e2e::wait_until_ticking(&ns, 6);
    // The pid is this test's unreaped child: it cannot have been reused.
    platform::signal::send(child.id(), platform::Signal::Int).unwrap();
    let done = parse_report(child.wait_with_output().unwrap());
    guard.disarm();
    assert_eq!(done.report["stopped"], true);
    let report_file = dir.path().join("report.json");
    std::fs::write(&report_file, done.report.to_string()).unwrap();
    let summary = python_check(&file, &report_file);
    assert_eq!(
        summary["keyframes"].as_array().unwrap().last().unwrap()[0],
        done.report["ticks"],
        "the end keyframe is the last tick run: {summary}"
    );
    assert_replays(&file, &done.report);
    assert_eq!(leftovers(&ns), Vec::<PathBuf>::new());
}

#[test]
fn a_run_whose_plant_dies_for_good_leaves_a_whole_recording_that_names_what_was_lost() {
    let dir = TempDir::new("rec-failed");
    let file = dir.path().join("run.mcap");
    let ns = Namespace::unique();
    let out = e2e::run_command(
        &ns,
        &[
            "--steps",
            "300",
            "--kill-plant",
            "60",
            "--restart",
            "never",
            "--record",
            file.to_str().unwrap(),
        ],
    )
    .output()
    .unwrap();
    assert!(!out.status.success(), "the run fails without its plant");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/check_recording.py");
    let checked = std::process::Command::new(e2e::recording::python())
        .arg(&script)
        .arg(&file)
        .arg("--valid")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&checked.stdout);
    assert!(checked.status.success(), "{stdout}");
    let summary: Value = serde_json::from_str(stdout.trim()).unwrap();
    let events: Vec<&str> = summary["events"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e.as_str().unwrap())
        .collect();
    assert!(
        events
            .iter()
            .any(|e| e.starts_with("plant") && e.contains("not restarted")),
        "{events:?}"
    );
    assert!(
        events.iter().any(|e| e.starts_with("the run failed")),
        "{events:?}"
    );
    assert_eq!(
        summary["counts"]["/replay/step"].as_u64(),
        Some(60),
        "{summary}"
    );
    // Nothing past the plant's death is invented: the replay stops at tick 60 and says so.
    let (code, r) = replay_json(&file, &[]);
    assert_eq!(code, 2, "{r}");
    assert_eq!(r["first_missing_tick"].as_u64(), Some(60), "{r}");
    assert_eq!(leftovers(&ns), Vec::<PathBuf>::new());
}

#[test]
fn log_with_an_mcap_extension_writes_a_recording_and_jsonl_stays_json_lines() {
    let dir = TempDir::new("rec-log");
    let mcap = dir.path().join("run.MCAP");
    let jsonl = dir.path().join("run.jsonl");
    for log in [&mcap, &jsonl] {
        let ns = Namespace::unique();
        parse_report(
            run_command_at(
                &bin_dir().join("supervisor"),
                Some(&ns),
                &["--steps", "30", "--log", log.to_str().unwrap()],
            )
            .output()
            .unwrap(),
        );
    }
    let (code, r) = replay_json(&mcap, &[]);
    assert_eq!((code, &r["verdict"]), (0, &Value::from("match")), "{r}");
    assert_eq!(step_ticks(&mcap).len(), 30);
    let first = std::fs::read_to_string(&jsonl).unwrap();
    assert!(
        first.starts_with("{\"kind\":\"header\""),
        "{}",
        &first[..80]
    );
}
