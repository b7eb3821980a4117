//! The program every agent of a run runs: the supervisor's own image (the built-in law), a
//! controller's executable, or a Python controller under its Python, checked before any
//! process starts so that a controller that cannot load never enters a restart loop.

use std::path::{Path, PathBuf};
use std::process::Command;

use scenario::ControllerSpec;

use super::Program;

/// Why the scenario's controller cannot run (exit 2, before any process starts).
#[derive(Debug, thiserror::Error)]
pub enum ControllerError {
    #[error("the controller {path} does not exist")]
    Missing { path: PathBuf },
    #[error("the controller {path} is not an executable file (a Python controller ends in .py)")]
    NotExecutable { path: PathBuf },
    #[error("--python `{python}` cannot be run: {reason}")]
    NoPython { python: String, reason: String },
    #[error(
        "`{python}` has no module formation_runtime, which a Python controller needs: install \
         it with `{python} -m pip install ./python` (in the runtime's source tree){detail}"
    )]
    NoModule { python: String, detail: String },
    #[error("the controller {path} does not load in `{python}`:\n{traceback}")]
    DoesNotLoad {
        path: PathBuf,
        python: String,
        traceback: String,
    },
}

/// What the check prints: which step failed, for the error to name.
const CHECK: &str = r#"
import sys
try:
    import formation_runtime
except Exception as e:
    print(f"{type(e).__name__}: {e}", file=sys.stderr)
    sys.exit(3)
import importlib.util, traceback
try:
    spec = importlib.util.spec_from_file_location("formation_controller", sys.argv[1])
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
except BaseException:
    traceback.print_exc()
    sys.exit(4)
"#;

/// The program of the agents that `spec` names (`None`: the built-in law), checked.
pub fn program(spec: &ControllerSpec) -> Result<Option<Program>, ControllerError> {
    let Some(path) = spec.path() else {
        return Ok(None);
    };
    if !path.exists() {
        return Err(ControllerError::Missing {
            path: path.to_path_buf(),
        });
    }
    if !spec.is_python() {
        return Program::at(path)
            .map(Some)
            .map_err(|_| ControllerError::NotExecutable {
                path: path.to_path_buf(),
            });
    }
    let python = spec.python();
    let file = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    check_python(python, &file)?;
    Ok(Some(Program::with_args(
        Path::new(python),
        vec![file.display().to_string()],
    )))
}

/// Runs the check of a Python controller: the Python runs, has `formation_runtime`, and the
/// file imports (its `if __name__ == "__main__"` part does not run).
fn check_python(python: &str, file: &Path) -> Result<(), ControllerError> {
    let out = Command::new(python)
        .args(["-c", CHECK])
        .arg(file)
        .output()
        .map_err(|e| ControllerError::NoPython {
            python: python.to_string(),
            reason: e.to_string(),
        })?;
    let stderr = String::from_utf8_lossy(&out.stderr).trim_end().to_string();
    match out.status.code() {
        Some(0) => Ok(()),
        Some(3) => Err(ControllerError::NoModule {
            python: python.to_string(),
            detail: if stderr.is_empty() {
                String::new()
            } else {
                format!(" ({stderr})")
            },
        }),
        Some(4) => Err(ControllerError::DoesNotLoad {
            path: file.to_path_buf(),
            python: python.to_string(),
            traceback: stderr,
        }),
        _ => Err(ControllerError::NoPython {
            python: python.to_string(),
            reason: format!("it exited with {}: {stderr}", out.status),
        }),
    }
}
