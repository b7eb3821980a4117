//! The command lines the plant and the agents are started with, and the scenario they are
//! given on stdin.

use std::path::Path;

use scenario::Scenario;
use wire::env::{INCARNATION_VAR, TOKEN_VAR};

/// What every child of a run is started with.
#[derive(Debug, Clone, Copy)]
pub struct CommandLines<'a> {
    /// The run's namespace.
    pub namespace: &'a str,
    pub poll_us: Option<u64>,
    /// `--cycle-log` of the first plant.
    pub cycle_log: Option<&'a Path>,
    /// `--period-log` of the first plant.
    pub period_log: Option<&'a Path>,
    /// `--record-every` of every plant (with a trajectory log).
    pub record_every: Option<u64>,
    /// `--record-steps` of every plant (with a recording).
    pub record_steps: bool,
}

impl CommandLines<'_> {
    fn common(&self) -> Vec<String> {
        let mut args = vec![
            "--namespace".to_string(),
            self.namespace.to_string(),
            "--scenario".to_string(),
            "-".to_string(),
        ];
        if let Some(us) = self.poll_us {
            args.extend(["--poll-us".to_string(), us.to_string()]);
        }
        args
    }

    /// The plant of `epoch`; a plant that replaces a dead one resumes at `resume_tick` (and
    /// leaves the cycle log to the first plant).
    pub fn plant(&self, epoch: u32, resume_tick: Option<u64>) -> Vec<String> {
        let mut args = self.common();
        args.extend(["--roster".to_string(), "--epoch".to_string()]);
        args.push(epoch.to_string());
        if resume_tick.is_none() {
            for (flag, path) in [
                ("--cycle-log", self.cycle_log),
                ("--period-log", self.period_log),
            ] {
                if let Some(path) = path {
                    args.push(flag.to_string());
                    args.push(path.display().to_string());
                }
            }
        }
        if let Some(every) = self.record_every {
            args.push("--record-every".to_string());
            args.push(every.to_string());
        }
        if self.record_steps {
            args.push("--record-steps".to_string());
        }
        if let Some(tick) = resume_tick {
            args.push("--start-tick".to_string());
            args.push(tick.to_string());
        }
        args
    }

    /// A spare agent (it learns its id when it is assigned).
    pub fn spare(&self) -> Vec<String> {
        let mut args = self.common();
        args.push("--spare".to_string());
        args
    }

    /// Agent `i` (0-based).
    pub fn agent(&self, i: usize) -> Vec<String> {
        let mut args = self.common();
        args.extend(["--id".to_string(), (i + 1).to_string()]);
        args
    }
}

/// The environment of an agent incarnation: its token and its incarnation number.
pub fn agent_env(token: u64, incarnation: u32) -> [(&'static str, String); 2] {
    [
        (TOKEN_VAR, token.to_string()),
        (INCARNATION_VAR, incarnation.to_string()),
    ]
}

/// The scenario as the children read it.
pub fn scenario_text(scenario: &Scenario) -> Result<String, toml::ser::Error> {
    scenario.to_toml()
}

/// The scenario of a plant that resumes from `positions` (`x_1, y_1, ...`), the last state
/// seen of the plant it replaces.
pub fn resumed_scenario_text(
    scenario: &Scenario,
    positions: &[f64],
) -> Result<String, toml::ser::Error> {
    let mut scenario = scenario.clone();
    scenario.formation.initial = Some(positions.chunks_exact(2).map(|xy| [xy[0], xy[1]]).collect());
    scenario_text(&scenario)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// With `log`: the cycle log there, the period log at `/tmp/periods.txt`.
    fn lines(log: Option<&Path>, record_every: Option<u64>) -> CommandLines<'_> {
        CommandLines {
            namespace: "run1",
            poll_us: Some(50),
            cycle_log: log,
            period_log: log.map(|_| Path::new("/tmp/periods.txt")),
            record_every,
            record_steps: false,
        }
    }

    #[test]
    fn the_first_plant_writes_the_per_tick_logs_and_a_resumed_one_says_where_it_starts() {
        let log = Path::new("/tmp/cycles.txt");
        assert_eq!(
            lines(Some(log), Some(10)).plant(0, None),
            [
                "--namespace",
                "run1",
                "--scenario",
                "-",
                "--poll-us",
                "50",
                "--roster",
                "--epoch",
                "0",
                "--cycle-log",
                "/tmp/cycles.txt",
                "--period-log",
                "/tmp/periods.txt",
                "--record-every",
                "10"
            ]
        );
        assert_eq!(
            lines(Some(log), Some(10)).plant(2, Some(345))[6..],
            [
                "--roster",
                "--epoch",
                "2",
                "--record-every",
                "10",
                "--start-tick",
                "345"
            ]
        );
        let recording = CommandLines {
            record_steps: true,
            ..lines(None, Some(10))
        };
        assert_eq!(
            recording.plant(1, Some(7))[6..],
            [
                "--roster",
                "--epoch",
                "1",
                "--record-every",
                "10",
                "--record-steps",
                "--start-tick",
                "7"
            ]
        );
        let plain = CommandLines {
            poll_us: None,
            ..lines(None, None)
        };
        assert_eq!(
            plain.plant(0, None),
            [
                "--namespace",
                "run1",
                "--scenario",
                "-",
                "--roster",
                "--epoch",
                "0"
            ]
        );
    }

    #[test]
    fn agents_are_1_based_and_get_their_token_and_incarnation_from_the_environment() {
        assert_eq!(
            lines(None, None).agent(2),
            [
                "--namespace",
                "run1",
                "--scenario",
                "-",
                "--poll-us",
                "50",
                "--id",
                "3"
            ]
        );
        assert_eq!(
            lines(None, None).spare()[4..],
            ["--poll-us", "50", "--spare"]
        );
        assert_eq!(
            agent_env(42, 7),
            [
                ("FORMATION_TOKEN", "42".to_string()),
                ("FORMATION_INCARNATION", "7".to_string())
            ]
        );
    }

    /// A resumed plant's scenario differs from the run's in its initial positions only (that
    /// any scenario comes back exactly from its TOML is the scenario crate's test).
    #[test]
    fn a_resumed_plant_gets_the_last_positions_and_nothing_else() {
        let mut s = Scenario::default();
        s.formation.n = 5;
        s.run.kill.push("2@10".into());
        let positions: Vec<f64> = (0..10).map(|k| f64::from(k) / 7.0).collect();
        let resumed = Scenario::from_toml(&resumed_scenario_text(&s, &positions).unwrap()).unwrap();
        let expected: Vec<[f64; 2]> = positions.chunks(2).map(|c| [c[0], c[1]]).collect();
        assert_eq!(resumed.formation.initial.as_deref(), Some(&expected[..]));
        let mut restored = resumed;
        restored.formation.initial = s.formation.initial.clone();
        assert_eq!(restored, s);
    }
}
