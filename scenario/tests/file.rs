//! Scenario parsing and validation: every bad input is refused with the field named.

use formation::{FormationSpec, Law};
use scenario::{RunSpec, Scenario, ScenarioError};

fn field_of(toml: &str) -> Option<&'static str> {
    match Scenario::from_toml(toml).and_then(|s| s.build()) {
        Ok(_) => None,
        Err(e) => Some(e.field().unwrap_or("<parse>")),
    }
}

#[test]
fn defaults_are_the_paper_c6v_example() {
    let s = Scenario::from_toml("").unwrap();
    assert_eq!(s, Scenario::default());
    let setup = s.build().unwrap();
    assert_eq!(setup.formation.n(), 6);
    assert_eq!(setup.formation.law(), Law::Augmented);
    assert_eq!(setup.formation.leader(), 0);
    assert_eq!(s.formation.removed_edge(), [6, 1]);
    assert_eq!(setup.initial.len(), 6);
    // Reproducible random initial positions within the spread.
    let again = Scenario::default().build().unwrap();
    assert_eq!(setup.initial, again.initial);
    assert!(
        setup
            .initial
            .iter()
            .all(|p| p.x.abs() <= 5.0 && p.y.abs() <= 5.0)
    );
    let other_seed = Scenario::new(
        FormationSpec {
            seed: 2,
            ..FormationSpec::default()
        },
        RunSpec::default(),
    )
    .build()
    .unwrap();
    assert_ne!(setup.initial, other_seed.initial);
}

#[test]
fn the_documented_example_parses() {
    let toml = r#"
n = 6
law = "augmented"
leader = 1
removed_edge = [6, 1]
phi0 = 0.0
orientation = "ccw"
dt = 0.05
steps = 3000
allow_unstable = false
initial = [[1.0, 2.0], [3.0, -1.0], [-2.0, 0.5], [0.0, 1.0], [2.5, 2.5], [-1.0, -3.0]]
"#;
    let setup = Scenario::from_toml(toml).unwrap().build().unwrap();
    assert_eq!(setup.initial[1].x, 3.0);
}

#[test]
fn bad_scenarios_name_their_field() {
    let cases: &[(&str, &str)] = &[
        ("n = 2", "n"),
        ("n = 1025", "n"),
        ("leader = 0", "leader"),
        ("leader = 7", "leader"),
        ("removed_edge = [1, 3]", "removed_edge"),
        ("removed_edge = [6, 7]", "removed_edge"),
        ("initial = [[0.0, 0.0]]", "initial"),
        (
            "n = 3\ninitial = [[0.0, 0.0], [1.0, 1.0], [1.0, nan]]",
            "initial",
        ),
        (
            "n = 3\ninitial = [[0.0, 0.0], [1.0, 1.0], [1.0, inf]]",
            "initial",
        ),
        ("phi0 = nan", "phi0"),
        ("dt = 0.0", "dt"),
        ("dt = -0.1", "dt"),
        ("dt = nan", "dt"),
        ("steps = 0", "steps"),
        ("dt = 0.6", "dt"),
        ("spread = 0.0", "spread"),
        ("rate_hz = 0.0", "rate_hz"),
        ("agent_timeout_ms = 0", "agent_timeout_ms"),
        ("max_speed = -1.0", "max_speed"),
        ("startup_timeout_ms = 0", "startup_timeout_ms"),
        ("chaos_kill_every_ms = 0", "chaos_kill_every_ms"),
        ("spares = 7", "spares"),
        ("steps = 100\nwarmup_ticks = 100", "warmup_ticks"),
        (
            "restart_backoff_ms = 50\nrestart_backoff_max_ms = 10",
            "restart_backoff_max_ms",
        ),
        ("kill = [\"9@10\"]", "kill"),
        ("kill = [\"x@10\"]", "kill"),
        ("hang = [\"2\"]", "hang"),
        ("law = \"maneuver\"\n[reference]\ns0 = 0.0", "reference.s0"),
        (
            "law = \"maneuver\"\n[reference]\nv0 = [1.0, 0.0]\n[[reference.segments]]\nduration = 1.0",
            "reference.segments",
        ),
        (
            "[[reference.segments]]\nduration = -1.0",
            "reference.segments",
        ),
    ];
    for (toml, field) in cases {
        assert_eq!(field_of(toml), Some(*field), "scenario `{toml}`");
    }
}

#[test]
fn a_warm_up_below_the_run_is_accepted() {
    assert_eq!(field_of("steps = 100\nwarmup_ticks = 99"), None);
}

#[test]
fn unstable_dt_is_accepted_only_when_asked() {
    assert_eq!(field_of("dt = 0.6"), Some("dt"));
    assert_eq!(field_of("dt = 0.6\nallow_unstable = true"), None);
    let e = Scenario::from_toml("dt = 0.6")
        .unwrap()
        .build()
        .unwrap_err();
    assert!(e.to_string().contains("dt_max"), "{e}");
}

#[test]
fn unknown_keys_and_bad_types_are_refused() {
    for toml in [
        "speed = 3",
        "n = \"six\"",
        "law = \"spiral\"",
        "orientation = \"up\"",
        "[reference]\nfoo = 1",
        "mode = \"fast\"",
        "restart = \"sometimes\"",
        "kill_plant = -1",
    ] {
        match Scenario::from_toml(toml) {
            Err(ScenarioError::Parse { message, .. }) => assert!(!message.is_empty()),
            other => panic!("`{toml}` was accepted: {other:?}"),
        }
    }
    let e = Scenario::from_toml("speed = 3").unwrap_err().to_string();
    assert!(e.contains("speed"), "{e}");
}

#[test]
fn odd_n_and_every_leader_build() {
    for n in [3, 5, 7, 1023] {
        for leader in [1, n / 2 + 1, n] {
            let s = Scenario::new(
                FormationSpec {
                    n,
                    leader: leader.into(),
                    ..FormationSpec::default()
                },
                RunSpec::default(),
            );
            assert!(s.build().is_ok(), "n={n} leader={leader}");
        }
    }
}

/// The scenario goes to the children as TOML: it must come back exactly, floats included.
#[test]
fn scenarios_survive_the_trip_to_the_children() {
    let mut s = Scenario::new(
        FormationSpec {
            n: 5,
            dt: 0.1 / 3.0,
            phi0: std::f64::consts::PI * 0.75,
            initial: Some(vec![
                [0.1, -1.0 / 3.0],
                [1e-17, 2.5],
                [-3.0, 4.0],
                [5.0, 6.0],
                [7.123456789012345, -8.0],
            ]),
            removed_edge: Some([2, 3]),
            ..FormationSpec::default()
        },
        RunSpec {
            chaos_kill_every_ms: Some(250),
            kill_plant: Some(40),
            spares: 3,
            ..RunSpec::default()
        },
    );
    s.run.kill.push("2@10".into());
    s.formation.reference.v0 = [0.25, -1.0 / 7.0];
    let text = s.to_toml().unwrap();
    assert_eq!(Scenario::from_toml(&text).unwrap(), s, "{text}");
    let default = Scenario::default();
    let default_text = default.to_toml().unwrap();
    assert_eq!(Scenario::from_toml(&default_text).unwrap(), default);
    // No spares: not written, so that a build from before the key reads the scenario.
    assert!(!default_text.contains("spares"), "{default_text}");
}

/// The formation's keys and the run's sit side by side in one table, as before they were
/// two types: a scenario file of either kind of key reads the same.
#[test]
fn formation_and_run_keys_share_one_table() {
    let s = Scenario::from_toml(
        "n = 8\nmode = \"realtime\"\nrate_hz = 250.0\nkill = [\"3@7\"]\nrestart = \"never\"\n\
         [reference]\nv0 = [1.0, 0.0]\n",
    )
    .unwrap();
    assert_eq!(s.formation.n, 8);
    assert_eq!(s.formation.reference.v0, [1.0, 0.0]);
    assert_eq!(s.run.mode, scenario::Mode::Realtime);
    assert_eq!(s.run.rate_hz, 250.0);
    assert_eq!(s.run.restart, scenario::RestartPolicy::Never);
    let setup = s.build().unwrap();
    assert_eq!(
        setup.kills,
        vec![scenario::TickFault {
            agent: 2,
            tick: 7,
            outage: None
        }]
    );
}

#[test]
fn a_tls_table_names_the_certificates_of_a_tls_listener() {
    let toml = "n = 6\nlisten = \"tls/0.0.0.0:7447\"\n\n[[hosts]]\nname = \"far\"\nagents = \"4-6\"\n\n\
                [tls]\nca = \"certs/ca.pem\"\ncert = \"certs/plant.pem\"\nkey = \"certs/plant.key\"\n";
    let s = Scenario::from_toml(toml).unwrap();
    let setup = s.build().unwrap();
    let tls = setup.hosts.tls.clone().expect("the tls files");
    assert_eq!(tls.key, std::path::Path::new("certs/plant.key"));
    assert!(setup.hosts.listen.unwrap().is_tls());
    let back = Scenario::from_toml(&s.to_toml().unwrap()).unwrap();
    assert_eq!(back, s);
    assert_eq!(
        field_of(
            "n = 6\nlisten = \"tls/0.0.0.0:7447\"\n[[hosts]]\nname = \"far\"\nagents = \"4-6\"\n"
        ),
        Some("tls")
    );
    assert!(Scenario::from_toml("[tls]\nca = \"a\"\nchain = \"b\"\n").is_err());
}

#[test]
fn hosts_tables_parse_and_survive_the_trip_to_the_children() {
    let toml = "n = 8\nlisten = \"tcp/127.0.0.1:9000\"\npartition = [\"far@10..20\"]\n\
                kill_host = [\"near@30\"]\n\n\
                [[hosts]]\nname = \"far\"\nagents = \"4-6\"\n\n\
                [[hosts]]\nname = \"near\"\nagents = [2, 8]\n";
    let s = Scenario::from_toml(toml).unwrap();
    let setup = s.build().unwrap();
    let plan = &setup.hosts;
    assert_eq!(plan.hosts.len(), 2);
    assert_eq!(plan.hosts[0].agents, [3, 4, 5]);
    assert_eq!(plan.hosts[1].agents, [1, 7]);
    assert_eq!(plan.listen.unwrap().to_string(), "tcp/127.0.0.1:9000");
    assert_eq!((plan.partitions[0].from, plan.partitions[0].to), (10, 20));
    assert_eq!((plan.kills[0].host, plan.kills[0].tick), (1, 30));
    let back = Scenario::from_toml(&s.to_toml().unwrap()).unwrap();
    assert_eq!(back, s);
    assert_eq!(
        field_of("n = 6\n[[hosts]]\nname = \"a\"\nagents = \"5-7\"\n"),
        Some("hosts")
    );
    assert_eq!(
        field_of(
            "n = 6\n[[hosts]]\nname = \"a\"\nagents = \"1-2\"\n[[hosts]]\nname = \"b\"\nagents = \"2\"\n"
        ),
        Some("hosts")
    );
    assert_eq!(
        field_of("n = 6\n[[hosts]]\nname = \"a\"\nagents = \"x\"\n"),
        Some("<parse>")
    );
    assert_eq!(field_of("kill_host = [\"a@3\"]\n"), Some("kill_host"));
    assert_eq!(field_of("listen = \"tcp/127.0.0.1:1\"\n"), Some("listen"));
}

#[test]
fn allow_missing_hosts_is_a_boolean_kept_through_the_trip_to_the_children() {
    assert!(!Scenario::default().run.allow_missing_hosts);
    let s = Scenario::from_toml(
        "n = 6\nallow_missing_hosts = true\n[[hosts]]\nname = \"far\"\nagents = \"4-6\"\n",
    )
    .unwrap();
    assert!(s.run.allow_missing_hosts);
    s.build().unwrap();
    let back = Scenario::from_toml(&s.to_toml().unwrap()).unwrap();
    assert_eq!(back, s);
    // Left out when false, so that a scenario without it reads as before the key existed.
    assert!(
        !Scenario::default()
            .to_toml()
            .unwrap()
            .contains("allow_missing_hosts")
    );
    assert_eq!(field_of("allow_missing_hosts = \"yes\"\n"), Some("<parse>"));
}

#[test]
fn a_trusted_build_skips_only_the_stability_check_and_computes_the_same_spectrum_on_demand() {
    let unstable = Scenario::from_toml("dt = 0.6").unwrap();
    assert!(unstable.build().is_err());
    // What the supervisor refuses, a child trusting it would run: children get only checked
    // scenarios.
    assert!(unstable.build_trusted().is_ok());
    // Every other check still holds.
    let bad_leader = Scenario::from_toml("leader = 9").unwrap();
    assert_eq!(
        bad_leader.build_trusted().err().and_then(|e| e.field()),
        Some("leader")
    );
    let s = Scenario::from_toml("n = 12\nleader = 3").unwrap();
    let (checked, trusted) = (s.build().unwrap(), s.build_trusted().unwrap());
    let (a, b) = (checked.spectrum(), trusted.spectrum());
    assert_eq!(
        (a.null_dim, a.lambda_min.to_bits(), a.lambda_max.to_bits()),
        (b.null_dim, b.lambda_min.to_bits(), b.lambda_max.to_bits())
    );
    assert_eq!(checked.formation.n(), trusted.formation.n());
    assert_eq!(checked.initial, trusted.initial);
}
