//! The scenario's `[controller]` table: which controller the agents run, and its parameters.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The Python a `.py` controller runs with when the scenario names none.
pub const DEFAULT_PYTHON: &str = "python3";

/// Which controller every agent runs, as `[controller]` writes it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, clap::Args)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerSpec {
    /// Run this controller in every agent instead of the built-in law: a `.py` file (run with
    /// `--python`; it calls `formation_runtime.serve(step)`) or an executable built with the
    /// `agent` crate (`agent::serve(MyController)`), started as `PATH --id I --namespace NS
    /// --scenario -`. Its gains come from the scenario's `[controller] params` table.
    #[arg(long = "controller", value_name = "PATH", help_heading = "Controller")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub path: Option<PathBuf>,
    /// The Python that runs a `.py` controller [default: python3]; it must have the
    /// `formation_runtime` package (`pip install ./python`).
    #[arg(long = "python", value_name = "PATH", help_heading = "Controller")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub python: Option<String>,
    /// Handed to the controller's `init` as written (TOML table; Python: a dict).
    #[arg(skip)]
    #[serde(skip_serializing_if = "toml::Table::is_empty")]
    pub params: toml::Table,
}

impl ControllerSpec {
    /// True when nothing is set: the built-in law, no parameters.
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }

    /// The controller's file, if it is not the built-in law.
    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }

    /// True when the controller is a Python file.
    pub fn is_python(&self) -> bool {
        self.path()
            .is_some_and(|p| p.extension().is_some_and(|e| e == "py"))
    }

    /// The Python to run a `.py` controller with.
    pub fn python(&self) -> &str {
        self.python.as_deref().unwrap_or(DEFAULT_PYTHON)
    }
}
