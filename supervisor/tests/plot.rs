//! The trajectory log and its plots, on logs simulated in-process with `formation`.

use std::path::{Path, PathBuf};
use std::process::Command;

use formation::{FormationSpec, Law, Reference, Vector2};
use recording::plot::{ImageFormat, PlotError, plot_log};
use recording::trajlog::{
    FaultRecord, HeldRecord, LogError, LogHeader, LogMeter, TickRecord, TimingRecord,
    TrajectoryLog, read_log,
};
use scenario::{RunSpec, Scenario};

/// A directory of its own for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("plot-tests")
        .join(name);
    std::fs::create_dir_all(&dir).expect("create the test directory");
    dir
}

/// Runs `scenario` with forward Euler the way the runtime does (tick k: measure p(t_k), compute
/// u(t_k), step) and logs it; returns what was written.
fn simulate(scenario: &Scenario, log_every: u64, path: &Path) -> (LogHeader, Vec<TickRecord>) {
    let setup = scenario.build().expect("a valid scenario");
    let header = LogHeader::new(&setup, log_every);
    let laws = setup.formation.agent_laws();
    let mut meter = LogMeter::new(&setup.formation);
    let mut log = TrajectoryLog::create(path, &header).expect("create the log");
    let dt = scenario.formation.dt;
    let mut p = setup.initial.clone();
    let mut u = vec![Vector2::zeros(); p.len()];
    let mut record = TickRecord::default();
    let mut written = Vec::new();
    for k in 0..=scenario.formation.steps {
        let t = k as f64 * dt;
        let last = k == scenario.formation.steps;
        if !last {
            for (law, u_i) in laws.iter().zip(u.iter_mut()) {
                let nbr: Vec<_> = law.neighbors().iter().map(|&j| p[j]).collect();
                *u_i = law.command(t, p[law.id()], &nbr);
            }
        }
        if log.wants(k) {
            record.tick = k;
            record.t = t;
            record.set_positions(&p);
            record.set_commands((!last).then_some(&u[..]));
            record.timing = Some(TimingRecord {
                cycle_us: 10.0 + k as f64,
                period_us: 1000.0,
            });
            meter.fill(&mut record);
            log.write_tick(&record).expect("write a tick");
            written.push(record.clone());
        }
        if !last {
            for (p_i, u_i) in p.iter_mut().zip(&u) {
                *p_i += dt * u_i;
            }
        }
    }
    log.finish().expect("finish the log");
    let euler = setup
        .formation
        .euler(&setup.initial, dt, scenario.formation.steps);
    assert_eq!(p, euler, "the test's loop is the formation's Euler scheme");
    (header, written)
}

fn maneuver() -> Scenario {
    Scenario::new(
        FormationSpec {
            law: Law::Maneuver,
            steps: 2000,
            reference: Reference {
                v0: [0.25, 0.1],
                omega0: 0.03,
                alpha0: 0.002,
                ..Reference::default()
            },
            ..FormationSpec::default()
        },
        RunSpec::default(),
    )
}

fn size(path: &Path) -> u64 {
    std::fs::metadata(path).map(|m| m.len()).unwrap_or(0)
}

#[test]
fn a_log_reads_back_as_written() {
    let dir = scratch("round-trip");
    let path = dir.join("default.jsonl");
    let scenario = Scenario::default();
    let (header, ticks) = simulate(&scenario, 10, &path);
    let read = read_log(&path).expect("read the log back");
    assert_eq!(read.header, header);
    assert_eq!(read.ticks, ticks);

    assert_eq!(header.n, 6);
    assert_eq!(header.leader, Some(1));
    assert_eq!(header.tree, vec![[1, 2], [2, 3], [3, 4], [4, 5], [5, 6]]);
    assert!(header.reference.is_none() && header.maneuver_anchor.is_none());
    let ticks_logged: Vec<u64> = read.ticks.iter().map(|t| t.tick).collect();
    assert_eq!(ticks_logged.len(), 301);
    assert_eq!(ticks_logged.last(), Some(&3000));
    assert!(read.ticks.iter().all(|t| t.reference.is_none()));
    let (first, last) = (&read.ticks[0], &read.ticks[300]);
    assert!(first.commands.is_some() && last.commands.is_none());
    // The augmented law converges to C6v.
    assert!(last.symmetry.cnv_full < 1e-6 * first.symmetry.cnv_full);

    let text = std::fs::read_to_string(&path).expect("read the text");
    let first_line = text.lines().next().unwrap_or_default();
    assert!(first_line.starts_with(r#"{"kind":"header","version":1,"n":6,"law":"augmented""#));
    assert!(
        text.lines()
            .nth(1)
            .unwrap_or_default()
            .starts_with(r#"{"kind":"tick","tick":0,"#)
    );
}

#[test]
fn a_maneuver_log_measures_in_the_moving_frame() {
    let dir = scratch("maneuver");
    let path = dir.join("maneuver.jsonl");
    let scenario = maneuver();
    let (header, _) = simulate(&scenario, 20, &path);
    let read = read_log(&path).expect("read the log back");
    assert_eq!(read.header, header);
    assert_eq!(
        header.reference.as_ref(),
        Some(&scenario.formation.reference)
    );
    let last = read.ticks.last().expect("ticks");
    let chi = scenario.formation.reference.at(last.t);
    let r = last.reference.expect("a maneuver logs its reference");
    assert_eq!(r.r, [chi.r.x, chi.r.y]);
    assert_eq!((r.theta, r.s), (chi.theta, chi.s));
    // In the world frame the formation has moved away from C_nv about the origin, in the moving
    // frame it has converged to it.
    assert!(last.symmetry.cnv_full < 1e-4 * read.ticks[0].symmetry.cnv_full);
    let centre = last.points().sum::<Vector2<f64>>() / 6.0;
    assert!((centre - chi.r).norm() < 1e-3 * chi.r.norm());
}

#[test]
fn plots_are_written_as_svg_and_png() {
    let dir = scratch("plots");
    let cases = [
        ("default", Scenario::default(), 5),
        ("maneuver", maneuver(), 5),
        (
            "n64",
            Scenario::new(
                FormationSpec {
                    n: 64,
                    steps: 4000,
                    ..FormationSpec::default()
                },
                RunSpec::default(),
            ),
            20,
        ),
    ];
    for (name, scenario, every) in cases {
        let log = dir.join(format!("{name}.jsonl"));
        simulate(&scenario, every, &log);
        for ext in ["svg", "png"] {
            let out = dir.join(format!("{name}.{ext}"));
            std::fs::remove_file(&out).ok();
            plot_log(&log, &out).expect("plot the log");
            assert!(
                size(&out) > 20_000,
                "{} is too small to hold the plot",
                out.display()
            );
            let bytes = std::fs::read(&out).expect("read the image");
            match ext {
                "png" => assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n")),
                _ => {
                    let svg = String::from_utf8_lossy(&bytes);
                    assert!(svg.starts_with("<svg"));
                    assert!(svg.contains(&format!("C{}v formation", scenario.formation.n)));
                    assert!(svg.contains("Symmetry error"));
                }
            }
        }
    }
}

#[test]
fn a_log_s_faults_and_held_ticks_read_back_and_are_marked_on_the_plot() {
    let dir = scratch("faults");
    let plain = dir.join("plain.jsonl");
    simulate(&Scenario::default(), 10, &plain);
    let fault = |tick, agent, cause: &str, recovered| FaultRecord {
        tick,
        agent,
        cause: cause.to_string(),
        injected: true,
        restarted: true,
        recovered_tick: recovered,
    };
    let faults = vec![
        fault(300, Some(2), "killed", Some(350)),
        fault(900, Some(5), "hung", Some(920)),
        fault(1500, None, "plant-killed", Some(1500)),
    ];
    let held = [
        HeldRecord {
            agent: 2,
            ticks: vec![[300, 349]],
        },
        HeldRecord {
            agent: 5,
            ticks: vec![[900, 919], [1200, 1202]],
        },
    ];
    let mut text = std::fs::read_to_string(&plain).expect("read the log");
    for f in &faults {
        text += &format!("{{\"kind\":\"fault\",{}\n", &json(f)[1..]);
    }
    // A kind of a later build is skipped, wherever it is after the header.
    text += "{\"kind\":\"annotation\",\"text\":\"later\"}\n";
    for h in &held {
        text += &format!("{{\"kind\":\"held\",{}\n", &json(h)[1..]);
    }
    let faulted = dir.join("faulted.jsonl");
    std::fs::write(&faulted, text).expect("write the log");

    let read = read_log(&faulted).expect("read the faulted log");
    assert_eq!(read.faults, faults);
    let mut expected = vec![Vec::new(); 6];
    expected[1] = vec![[300, 349]];
    expected[4] = vec![[900, 919], [1200, 1202]];
    assert_eq!(read.held, Some(expected));
    // A log from before fault lines reads as it did: no faults, held ticks not known.
    let old = read_log(&plain).expect("read the plain log");
    assert!(old.faults.is_empty() && old.held.is_none());

    let svg = |log: &Path, name: &str| {
        let out = dir.join(name);
        plot_log(log, &out).expect("plot");
        std::fs::read_to_string(&out).expect("read the svg")
    };
    let marked = svg(&faulted, "faulted.svg");
    for label in [
        "held (u = 0), in its colour: agent 2, 5",
        "agent killed (1: agent 2)",
        "agent hung (1: agent 5)",
        "agent restarted (first answer) (2: agent 2, 5)",
        "plant killed (1)",
        "plant restarted (1)",
    ] {
        assert!(marked.contains(label), "the legend should say {label}");
    }
    let png = dir.join("faulted.png");
    plot_log(&faulted, &png).expect("plot a png");
    assert!(std::fs::read(&png).is_ok_and(|b| b.starts_with(b"\x89PNG\r\n\x1a\n")));
    let unmarked = svg(&plain, "plain.svg");
    assert!(!unmarked.contains("agent killed") && !unmarked.contains("held (u = 0)"));
}

fn json(value: &impl serde::Serialize) -> String {
    serde_json::to_string(value).expect("serialize")
}

#[test]
fn bad_logs_name_the_file_and_the_line() {
    let dir = scratch("bad");
    let good = dir.join("good.jsonl");
    simulate(
        &Scenario::new(
            FormationSpec {
                steps: 40,
                ..FormationSpec::default()
            },
            RunSpec::default(),
        ),
        10,
        &good,
    );
    let text = std::fs::read_to_string(&good).expect("read the log");
    let lines: Vec<&str> = text.lines().collect();

    let write = |name: &str, body: String| {
        let path = dir.join(name);
        std::fs::write(&path, body).expect("write a bad log");
        path
    };
    let expect_bad = |path: &Path, line: usize, needle: &str| match read_log(path) {
        Err(e @ LogError::Bad { line: l, .. }) => {
            let message = e.to_string();
            assert_eq!(l, line, "{message}");
            assert!(
                message.starts_with(&format!("{}:{line}: ", path.display())),
                "{message}"
            );
            assert!(
                message.contains(needle),
                "{message} should mention {needle}"
            );
        }
        other => panic!(
            "{}: expected a bad-line error, got {other:?}",
            path.display()
        ),
    };

    let garbage = write(
        "garbage.jsonl",
        format!("{}\n{}\n{{\"kind\":\"tick\", oops\n", lines[0], lines[1]),
    );
    expect_bad(&garbage, 3, "column");

    let headless = write("headless.jsonl", format!("{}\n", lines[1]));
    expect_bad(&headless, 1, "before the header");

    let truncated = &lines[2][..lines[2].len() / 2];
    let cut = write(
        "cut.jsonl",
        format!("{}\n{}\n{truncated}", lines[0], lines[1]),
    );
    expect_bad(&cut, 3, "EOF");

    let mut tick: serde_json::Value = serde_json::from_str(lines[1]).expect("a tick line");
    if let Some(p) = tick["positions"].as_array_mut() {
        p.pop();
    }
    let wrong_n = write("wrong-n.jsonl", format!("{}\n{tick}\n", lines[0]));
    expect_bad(&wrong_n, 2, "5 positions, the header says n = 6");

    let backwards = write(
        "backwards.jsonl",
        format!("{}\n{}\n{}\n", lines[0], lines[2], lines[1]),
    );
    expect_bad(&backwards, 3, "ticks must increase");

    let unknown = write(
        "unknown.jsonl",
        lines[0].replacen(r#""kind":"header""#, r#""kind":"banner""#, 1) + "\n",
    );
    expect_bad(&unknown, 1, "banner");

    let future = write(
        "future.jsonl",
        lines[0].replacen(r#""version":1"#, r#""version":7"#, 1) + "\n",
    );
    expect_bad(&future, 1, "version 7");

    let empty = write("empty.jsonl", String::new());
    assert!(matches!(read_log(&empty), Err(LogError::Empty { .. })));

    let missing = dir.join("missing.jsonl");
    let e = read_log(&missing).expect_err("a missing file");
    assert!(e.to_string().contains("missing.jsonl"), "{e}");

    // A log with a header and no ticks reads, but there is nothing to plot.
    let header_only = write("header-only.jsonl", format!("{}\n", lines[0]));
    assert!(read_log(&header_only).is_ok_and(|t| t.ticks.is_empty()));
    let e = plot_log(&header_only, &dir.join("x.svg")).expect_err("no ticks");
    assert!(
        matches!(e, PlotError::NoTicks { .. }) && e.is_bad_input(),
        "{e}"
    );
}

#[test]
fn numbers_that_are_not_finite_read_back_as_nan() {
    let dir = scratch("nan");
    let path = dir.join("nan.jsonl");
    let setup = Scenario::default().build().expect("default scenario");
    let header = LogHeader::new(&setup, 1);
    let mut log = TrajectoryLog::create(&path, &header).expect("create");
    let mut record = TickRecord::default();
    let mut p = setup.initial.clone();
    p[2].x = f64::INFINITY;
    p[3].y = f64::NAN;
    record.set_positions(&p);
    LogMeter::new(&setup.formation).fill(&mut record);
    log.write_tick(&record).expect("write");
    log.finish().expect("finish");
    let read = read_log(&path).expect("read");
    let q = &read.ticks[0].positions;
    assert!(q[2][0].is_nan() && q[3][1].is_nan());
    assert_eq!(q[0], record.positions[0]);
    assert!(read.ticks[0].symmetry.cnv_full.is_nan());
    let out = dir.join("nan.svg");
    plot_log(&path, &out).expect("a diverged log still plots");
}

#[test]
fn a_record_of_the_wrong_size_is_refused() {
    let dir = scratch("size");
    let setup = Scenario::default().build().expect("default scenario");
    let path = dir.join("size.jsonl");
    let mut log = TrajectoryLog::create(&path, &LogHeader::new(&setup, 1)).expect("create");
    let mut record = TickRecord::default();
    record.set_positions(&setup.initial[..5]);
    let e = log
        .write_tick(&record)
        .expect_err("5 positions for 6 agents");
    assert!(e.to_string().contains("5 positions"), "{e}");
}

#[test]
fn the_image_format_comes_from_the_extension() {
    assert_eq!(
        ImageFormat::from_path(Path::new("a.svg")).ok(),
        Some(ImageFormat::Svg)
    );
    assert_eq!(
        ImageFormat::from_path(Path::new("b/A.PNG")).ok(),
        Some(ImageFormat::Png)
    );
    for bad in ["a.jpg", "a", "svg"] {
        let e = ImageFormat::from_path(Path::new(bad)).expect_err(bad);
        assert!(
            e.is_bad_input() && e.to_string().contains(".svg or .png"),
            "{e}"
        );
    }
}

#[test]
fn the_plot_command_exits_2_on_bad_input() {
    let dir = scratch("cli");
    let log = dir.join("small.jsonl");
    simulate(
        &Scenario::new(
            FormationSpec {
                steps: 100,
                ..FormationSpec::default()
            },
            RunSpec::default(),
        ),
        10,
        &log,
    );
    let supervisor = env!("CARGO_BIN_EXE_supervisor");
    let run = |args: &[&std::ffi::OsStr]| Command::new(supervisor).arg("plot").args(args).output();

    let out = dir.join("small.gif");
    let o = run(&[log.as_os_str(), "--out".as_ref(), out.as_os_str()]).expect("run supervisor");
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("small.gif") && stderr.contains(".svg or .png"),
        "{stderr}"
    );

    let missing = dir.join("missing.jsonl");
    let out = dir.join("small.svg");
    let o = run(&[missing.as_os_str(), "--out".as_ref(), out.as_os_str()]).expect("run");
    assert_eq!(o.status.code(), Some(2));

    let o = run(&[log.as_os_str(), "--out".as_ref(), out.as_os_str()]).expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(size(&out) > 20_000);
}
