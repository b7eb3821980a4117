//! The flags: one per field, given on top of the file; a flag not given leaves the file's value.

use clap::Parser;
use scenario::{Mode, RestartPolicy, Scenario, ScenarioArgs};

#[derive(Debug, Parser)]
struct Cli {
    #[command(flatten)]
    scenario: ScenarioArgs,
}

fn parse(args: &[&str]) -> Scenario {
    let cli = Cli::try_parse_from(std::iter::once("run").chain(args.iter().copied()))
        .unwrap_or_else(|e| panic!("{args:?}: {e}"));
    cli.scenario.scenario().unwrap()
}

/// A scenario file in a scratch directory, removed on drop.
struct File(std::path::PathBuf);

impl File {
    fn new(tag: &str, text: &str) -> Self {
        let path =
            std::env::temp_dir().join(format!("scenario-flags-{}-{tag}.toml", std::process::id()));
        std::fs::write(&path, text).unwrap();
        Self(path)
    }

    fn arg(&self) -> &str {
        self.0.to_str().unwrap()
    }
}

impl Drop for File {
    fn drop(&mut self) {
        std::fs::remove_file(&self.0).ok();
    }
}

#[test]
fn no_flags_is_the_default_scenario() {
    assert_eq!(parse(&[]), Scenario::default());
}

#[test]
fn every_kind_of_flag_sets_its_field() {
    let s = parse(&[
        "--n",
        "8",
        "--law",
        "free-reflection",
        "--leader",
        "3",
        "--removed-edge",
        "4,5",
        "--phi0",
        "-0.5",
        "--orientation",
        "cw",
        "--dt",
        "0.01",
        "--steps",
        "77",
        "--allow-unstable",
        "--seed",
        "9",
        "--spread",
        "2.5",
        "--maneuver-anchor",
        "none",
        "--mode",
        "realtime",
        "--rate-hz",
        "200",
        "--agent-timeout-ms",
        "30",
        "--max-command-age-ms",
        "7.5",
        "--max-speed",
        "3",
        "--restart",
        "always",
        "--max-restarts",
        "4",
        "--restart-backoff-ms",
        "5",
        "--restart-backoff-max-ms",
        "50",
        "--startup-timeout-ms",
        "900",
        "--spares",
        "2",
        "--kill",
        "2@10",
        "--kill",
        "3@20",
        "--hang",
        "1@5",
        "--chaos-kill-every",
        "250",
        "--chaos-seed",
        "11",
        "--kill-plant",
        "40",
    ]);
    let f = &s.formation;
    assert_eq!(f.n, 8);
    assert_eq!(f.law, formation::Law::FreeReflection);
    assert_eq!(f.leader, formation::Leader::Agent(3));
    assert_eq!(f.removed_edge, Some([4, 5]));
    assert_eq!(f.phi0, -0.5);
    assert_eq!(f.orientation, formation::Orientation::Cw);
    assert_eq!(f.dt, 0.01);
    assert_eq!(f.steps, 77);
    assert!(f.allow_unstable);
    assert_eq!(f.seed, 9);
    assert_eq!(f.spread, 2.5);
    assert_eq!(f.maneuver_anchor, formation::ManeuverAnchor::None);
    let r = &s.run;
    assert_eq!(r.mode, Mode::Realtime);
    assert_eq!(r.rate_hz, 200.0);
    assert_eq!(r.agent_timeout_ms, 30);
    assert_eq!(r.max_command_age_ms, 7.5);
    assert_eq!(r.max_speed, 3.0);
    assert_eq!(r.restart, RestartPolicy::Always);
    assert_eq!(r.max_restarts, 4);
    assert_eq!(r.restart_backoff_ms, 5);
    assert_eq!(r.restart_backoff_max_ms, 50);
    assert_eq!(r.startup_timeout_ms, 900);
    assert_eq!(r.spares, 2);
    assert_eq!(r.kill, ["2@10", "3@20"]);
    assert_eq!(r.hang, ["1@5"]);
    assert_eq!(r.chaos_kill_every_ms, Some(250));
    assert_eq!(r.chaos_seed, 11);
    assert_eq!(r.kill_plant, Some(40));
}

#[test]
fn flags_override_the_file_and_leave_the_rest_as_it_says() {
    let file = File::new(
        "override",
        "n = 7\ndt = 0.02\nallow_unstable = true\nmode = \"realtime\"\nrate_hz = 300.0\n\
         kill = [\"1@3\"]\nrestart = \"never\"\n",
    );
    let s = parse(&[
        "--scenario",
        file.arg(),
        "--n",
        "9",
        "--rate-hz",
        "50",
        "--kill",
        "2@4",
    ]);
    assert_eq!(s.formation.n, 9, "the flag wins");
    assert_eq!(s.run.rate_hz, 50.0, "the flag wins");
    assert_eq!(s.formation.dt, 0.02, "no flag: the file's value");
    assert!(s.formation.allow_unstable, "no flag: the file's true stays");
    assert_eq!(s.run.mode, Mode::Realtime, "no flag: the file's value");
    assert_eq!(
        s.run.restart,
        RestartPolicy::Never,
        "no flag: the file's value"
    );
    assert_eq!(
        s.run.kill,
        ["1@3", "2@4"],
        "fault flags add to the file's list"
    );
    assert!(s.run.hang.is_empty());
}

#[test]
fn a_missing_file_and_a_bad_flag_are_refused() {
    let cli = Cli::try_parse_from(["run", "--scenario", "/no/such/scenario.toml"]).unwrap();
    let e = cli.scenario.scenario().unwrap_err();
    assert!(e.to_string().contains("/no/such/scenario.toml"), "{e}");
    for bad in [
        &["--n", "six"][..],
        &["--law", "spiral"],
        &["--removed-edge", "4"],
        &["--mode", "fast"],
        &["--allow-unstable", "yes"],
    ] {
        let args = std::iter::once("run").chain(bad.iter().copied());
        assert!(Cli::try_parse_from(args).is_err(), "{bad:?} was accepted");
    }
}

#[test]
fn help_names_every_flag_under_its_heading() {
    use clap::CommandFactory as _;
    let help = Cli::command().render_long_help().to_string();
    for heading in ["Formation:", "Runtime:", "Supervision:", "Fault injection:"] {
        assert!(help.contains(heading), "{heading} missing:\n{help}");
    }
    for flag in [
        "--scenario <FILE>",
        "--removed-edge <A,B>",
        "--chaos-kill-every <MS>",
        "--kill <AGENT@TICK[+N]>",
        "--outage-ticks <TICKS>",
        "--allow-unstable",
        "--max-command-age-ms",
    ] {
        assert!(help.contains(flag), "{flag} missing:\n{help}");
    }
}

#[test]
fn sched_is_other_by_default_and_fifo_with_a_priority_on_request() {
    use scenario::Sched;
    assert_eq!(parse(&[]).run.sched, Sched::Other);
    assert!(!parse(&[]).run.sched_agents);
    assert_eq!(
        parse(&["--sched", "fifo"]).run.sched,
        Sched::Fifo(Sched::DEFAULT_FIFO_PRIORITY)
    );
    let s = parse(&["--sched", "fifo:80", "--sched-agents"]);
    assert_eq!((s.run.sched, s.run.sched_agents), (Sched::Fifo(80), true));
    let f = File::new("sched", "sched = \"fifo:7\"\nsched_agents = true\n");
    let s = parse(&["--scenario", f.arg(), "--sched", "fifo:9"]);
    assert_eq!((s.run.sched, s.run.sched_agents), (Sched::Fifo(9), true));
    let s = parse(&["--scenario", f.arg()]);
    assert_eq!((s.run.sched, s.run.sched_agents), (Sched::Fifo(7), true));
    // A round trip through the TOML the supervisor hands its children.
    let text = toml::to_string(&s).unwrap();
    assert_eq!(Scenario::from_toml(&text).unwrap(), s);
    // The default is not written: a build without the key reads the file alike.
    assert!(
        !toml::to_string(&Scenario::default())
            .unwrap()
            .contains("sched")
    );
}

#[test]
fn a_bad_sched_is_refused() {
    for bad in [
        "fifo:0", "fifo:100", "rr", "fifo:", "fifo:x", "FIFO", "other:3",
    ] {
        let e = Cli::try_parse_from(["run", "--sched", bad]).unwrap_err();
        assert!(e.to_string().contains("fifo:PRIO"), "{bad}: {e}");
        let toml = format!("sched = \"{bad}\"");
        assert!(Scenario::from_toml(&toml).is_err(), "{bad} in a file");
    }
    let e = Cli::try_parse_from(["run", "--sched-agents"])
        .unwrap()
        .scenario
        .setup()
        .unwrap_err();
    assert_eq!(e.field(), Some("sched_agents"), "{e}");
}
