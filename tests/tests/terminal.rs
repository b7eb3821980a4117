//! What a user sees on the terminal: the runtime's own lines only.

use e2e::{Namespace, assert_nothing_left, run};

/// A line of iceoryx2's own log format: `<n> [W] "origin"`, or the message behind `| `.
fn is_iceoryx2_line(line: &str) -> bool {
    let mut words = line.split_whitespace();
    let stamped = words.next().is_some_and(|w| w.parse::<u64>().is_ok())
        && words
            .next()
            .is_some_and(|w| w.starts_with('[') && w.ends_with(']') && w.len() == 3);
    stamped || line.starts_with("| ") || line.contains("Config::global_config()")
}

#[test]
fn iceoryx2_s_format_is_recognised() {
    assert!(is_iceoryx2_line("0 [W] \"Config::global_config()\""));
    assert!(is_iceoryx2_line(
        "| No config file was loaded, a config with default values will be used."
    ));
    assert!(!is_iceoryx2_line("warning: agent 3: restarted"));
}

/// A realtime run with chaos, whose dead agents' nodes iceoryx2 cleans up (where it asked for
/// a global config and said so on the terminal): every line on stderr is the runtime's own.
#[test]
fn a_realtime_chaos_run_prints_no_line_of_iceoryx2() {
    let ns = Namespace::unique();
    let run = run(
        &ns,
        &[
            &e2e::realtime("8", "1000", "3000")[..],
            &["--chaos-kill-every", "300", "--chaos-seed", "3"][..],
        ]
        .concat(),
    );
    let kills = run.report["faults"]["events"]
        .as_array()
        .map_or(0, |events| events.len());
    assert!(kills > 0, "chaos killed nobody: {}", run.report["faults"]);
    let stderr = run.stderr();
    let foreign: Vec<&str> = stderr.lines().filter(|l| is_iceoryx2_line(l)).collect();
    assert!(
        foreign.is_empty(),
        "iceoryx2's own lines reached the terminal:\n{}",
        foreign.join("\n")
    );
    assert_nothing_left(&ns);
}
