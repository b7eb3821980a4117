//! `leader = "auto"`: the agent whose anchor makes the formation converge fastest.

use formation::{FormationSpec, Law, Leader, spectrum};

fn lambda_min(n: usize, leader: usize) -> f64 {
    let setup = FormationSpec {
        n,
        leader: leader.into(),
        ..FormationSpec::default()
    }
    .build()
    .expect("a valid spec");
    spectrum(&setup.formation).lambda_min
}

#[test]
fn auto_picks_the_largest_lambda_min_in_the_middle_of_the_path() {
    let setup = FormationSpec {
        n: 12,
        leader: Leader::Auto,
        ..FormationSpec::default()
    }
    .build()
    .expect("a valid spec");
    let choice = setup
        .leader_choice
        .expect("the augmented law has an anchor");
    // The path is 1-2-...-12: its middle agents are 6 and 7, mirror images; the smaller wins.
    assert_eq!(choice.leader, 6, "{choice:?}");
    assert_eq!(setup.formation.leader(), 5);
    assert_eq!(setup.spec.leader, Leader::Agent(6));
    let every: Vec<f64> = (1..=12).map(|l| lambda_min(12, l)).collect();
    let best = every.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let worst = every.iter().copied().fold(f64::INFINITY, f64::min);
    assert_eq!(choice.lambda_min, best);
    assert_eq!(choice.worst_lambda_min, worst);
    assert_eq!(choice.worst, 1, "the path's ends anchor worst: {every:?}");
    assert!(
        (best - 0.0476).abs() < 1e-4 && (worst - 0.0171).abs() < 1e-4,
        "{every:?}"
    );
    assert_eq!(spectrum(&setup.formation).lambda_min, best);
}

#[test]
fn auto_follows_the_tree_not_the_labels() {
    // Without the edge 3-4 the path runs 4-5-6-7-1-2-3: its middle is agent 7.
    let setup = FormationSpec {
        n: 7,
        leader: Leader::Auto,
        removed_edge: Some([3, 4]),
        ..FormationSpec::default()
    }
    .build()
    .expect("a valid spec");
    assert_eq!(setup.leader_choice.map(|c| c.leader), Some(7));
}

#[test]
fn auto_without_an_anchor_keeps_agent_one_and_says_there_was_no_choice() {
    let setup = FormationSpec {
        n: 6,
        law: Law::Rotational,
        leader: Leader::Auto,
        ..FormationSpec::default()
    }
    .build()
    .expect("a valid spec");
    assert_eq!(setup.leader_choice, None);
    assert_eq!(setup.spec.leader, Leader::Agent(1));
}

#[test]
fn leader_is_a_number_or_auto_in_files_and_flags() {
    let parse = |text: &str| toml::from_str::<FormationSpec>(text).map(|s| s.leader);
    assert_eq!(parse("leader = 3"), Ok(Leader::Agent(3)));
    assert_eq!(parse("leader = \"auto\""), Ok(Leader::Auto));
    for bad in ["leader = \"middle\"", "leader = -2", "leader = 1.5"] {
        assert!(parse(bad).is_err(), "{bad} was accepted");
    }
    assert_eq!("auto".parse::<Leader>(), Ok(Leader::Auto));
    assert_eq!("4".parse::<Leader>(), Ok(Leader::Agent(4)));
    assert!("x".parse::<Leader>().is_err());
    // Back to TOML as it was written.
    let spec = FormationSpec {
        leader: Leader::Auto,
        ..FormationSpec::default()
    };
    let text = toml::to_string(&spec).expect("serializes");
    assert!(text.contains("leader = \"auto\""), "{text}");
}
