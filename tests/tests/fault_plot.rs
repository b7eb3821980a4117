//! `supervisor plot` of a lockstep run with faults: the JSON-lines log and the recording both
//! carry the report's fault events and held ticks, and the plot marks them.

use std::path::Path;

use e2e::{Namespace, TempDir, assert_nothing_left, fault_events, held, run};
use recording::plot::plot_log;
use recording::replay::{Recording, trajectory};
use recording::trajlog::{FaultRecord, read_log};

/// The report's fault log as the log's fault lines say it.
fn report_faults(report: &serde_json::Value) -> Vec<FaultRecord> {
    fault_events(report)
        .iter()
        .map(|e| FaultRecord {
            tick: e["tick"].as_u64().unwrap(),
            agent: e["agent"].as_u64().map(|a| a as usize),
            cause: e["cause"].as_str().unwrap().to_string(),
            injected: e["injected"].as_bool().unwrap(),
            restarted: e["restarted"].as_bool().unwrap(),
            recovered_tick: e["recovered_tick"].as_u64(),
        })
        .collect()
}

/// Plots `from` as a PNG and an SVG; returns the SVG's text.
fn plot(from: &Path, dir: &Path, name: &str) -> String {
    let png = dir.join(format!("{name}.png"));
    plot_log(from, &png).unwrap_or_else(|e| panic!("plot {}: {e}", from.display()));
    let bytes = std::fs::read(&png).unwrap();
    assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n") && bytes.len() > 20_000);
    let svg = dir.join(format!("{name}.svg"));
    plot_log(from, &svg).unwrap_or_else(|e| panic!("plot {}: {e}", from.display()));
    std::fs::read_to_string(&svg).unwrap()
}

#[test]
fn the_log_and_the_recording_of_a_faulted_lockstep_run_carry_its_faults_to_the_plot() {
    let dir = TempDir::new("fault-plot");
    let log = dir.path().join("run.jsonl");
    let mcap = dir.path().join("run.mcap");
    let ns = Namespace::unique();
    let done = run(
        &ns,
        &[
            "--steps",
            "3000",
            "--dt",
            "0.05",
            "--kill",
            "2@300+50",
            "--kill",
            "5@700",
            "--hang",
            "3@900+20",
            "--kill-plant",
            "1500",
            "--chaos-kill-every",
            "50000",
            "--chaos-seed",
            "7",
            "--outage-ticks",
            "3",
            "--log",
            log.to_str().unwrap(),
            "--log-every",
            "10",
            "--record",
            mcap.to_str().unwrap(),
        ],
    );
    assert_nothing_left(&ns);
    let r = &done.report;
    let faults = report_faults(r);
    let causes: Vec<&str> = faults.iter().map(|f| f.cause.as_str()).collect();
    for cause in ["killed", "hung", "plant-killed", "chaos"] {
        assert!(causes.contains(&cause), "{cause} in {faults:?}");
    }
    let report_held = held(r);
    assert_eq!(report_held[1].first(), Some(&[300, 349]));
    assert_eq!(report_held[2].first(), Some(&[900, 919]));

    let from_log = read_log(&log).unwrap();
    assert_eq!(from_log.faults, faults, "the log's fault lines");
    assert_eq!(
        from_log.held.as_ref(),
        Some(&report_held),
        "the log's held lines"
    );

    let recording = Recording::read(&mcap).unwrap();
    let from_recording = trajectory(&recording);
    assert_eq!(
        from_recording.faults, faults,
        "the recording's /supervisor/events"
    );
    assert_eq!(
        from_recording.held.as_ref(),
        Some(&report_held),
        "the recording's steps"
    );

    for (from, name) in [(&log, "log"), (&mcap, "recording")] {
        let svg = plot(from, dir.path(), name);
        for label in [
            "held (u = 0)",
            "agent killed",
            "agent hung (1: agent 3)",
            "agent restarted (first answer)",
            "plant killed (1)",
            "plant restarted (1)",
        ] {
            assert!(
                svg.contains(label),
                "the plot of the {name} should say {label}"
            );
        }
    }
}
