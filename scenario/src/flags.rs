//! The scenario as flags: `--scenario FILE`, then one flag per field on top of it.
//!
//! The flags are the fields' own (`#[arg]` on [`formation::FormationSpec`] and
//! [`crate::RunSpec`]); none is required, and a flag that is not given leaves its field as the
//! file has it: the file is read first, then clap updates exactly the fields whose flags were
//! given (`FromArgMatches::update_from_arg_matches`). The lists of faults are the one
//! exception, and so are the remote hosts: their flags add to the file's entries.

use std::path::PathBuf;

use clap::{Arg, ArgMatches, Args, Command, FromArgMatches};

use crate::{Scenario, ScenarioError, Setup};

/// The id and flag of the scenario file.
const FILE: &str = "scenario";

/// `--scenario FILE` and one `--FIELD VALUE` flag per scenario field; flags override the file.
#[derive(Debug, Clone, Default)]
pub struct ScenarioArgs {
    file: Option<PathBuf>,
    /// What the command line said, for the fields' flags.
    matches: ArgMatches,
}

impl ScenarioArgs {
    /// The scenario file (or the defaults) with every given flag applied on top.
    pub fn scenario(&self) -> Result<Scenario, ScenarioError> {
        let mut s = match &self.file {
            Some(path) => Scenario::from_file(path)?,
            None => Scenario::default(),
        };
        let (kill, hang) = (s.run.kill.clone(), s.run.hang.clone());
        let (hosts, partition, kill_host, standby) = (
            s.run.hosts.clone(),
            s.run.partition.clone(),
            s.run.kill_host.clone(),
            s.run.standby.clone(),
        );
        s.update_from_arg_matches(&self.matches)
            .map_err(|e| ScenarioError::Parse {
                path: "<flags>".into(),
                message: e.to_string(),
            })?;
        // The ids of the fault lists' flags are their fields' names.
        if self.matches.contains_id("kill") {
            s.run.kill = [kill, std::mem::take(&mut s.run.kill)].concat();
        }
        if self.matches.contains_id("hang") {
            s.run.hang = [hang, std::mem::take(&mut s.run.hang)].concat();
        }
        if self.matches.contains_id("hosts") {
            s.run.hosts = [hosts, std::mem::take(&mut s.run.hosts)].concat();
        }
        if self.matches.contains_id("partition") {
            s.run.partition = [partition, std::mem::take(&mut s.run.partition)].concat();
        }
        if self.matches.contains_id("kill_host") {
            s.run.kill_host = [kill_host, std::mem::take(&mut s.run.kill_host)].concat();
        }
        if self.matches.contains_id("standby") {
            s.run.standby = [standby, std::mem::take(&mut s.run.standby)].concat();
        }
        Ok(s)
    }

    /// Loads, overrides and validates.
    pub fn setup(&self) -> Result<Setup, ScenarioError> {
        self.scenario()?.build()
    }
}

impl Args for ScenarioArgs {
    fn augment_args(cmd: Command) -> Command {
        Scenario::augment_args(cmd.arg(file_arg()))
    }

    fn augment_args_for_update(cmd: Command) -> Command {
        Scenario::augment_args_for_update(cmd.arg(file_arg()))
    }
}

fn file_arg() -> Arg {
    Arg::new(FILE)
        .long(FILE)
        .value_name("FILE")
        .value_parser(clap::value_parser!(PathBuf))
        .help("Scenario TOML file (every field optional; defaults: the paper's C6v example)")
}

impl FromArgMatches for ScenarioArgs {
    fn from_arg_matches(matches: &ArgMatches) -> Result<Self, clap::Error> {
        Ok(Self {
            file: matches.get_one::<PathBuf>(FILE).cloned(),
            matches: matches.clone(),
        })
    }

    fn update_from_arg_matches(&mut self, matches: &ArgMatches) -> Result<(), clap::Error> {
        *self = Self::from_arg_matches(matches)?;
        Ok(())
    }
}
