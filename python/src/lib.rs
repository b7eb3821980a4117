//! `formation_runtime`: a controller written in Python runs in every agent process.
//!
//! ```python
//! import formation_runtime as fr
//!
//! def step(obs):
//!     return -obs.position          # any sequence of 2 floats
//!
//! if __name__ == "__main__":
//!     fr.serve(step)
//! ```
//!
//! `supervisor run --controller ctl.py --python PY` starts `PY ctl.py --id I --namespace NS
//! --scenario -` for every agent; `serve` hands the process to the Rust agent
//! (`agent::serve_with_args`), which owns the loop, its waits and its faults, and calls the
//! Python `step` once per tick through [`PyController`]. The GIL is released while Rust waits,
//! so Python threads of the controller's own keep running between ticks.

mod convert;
mod observation;
mod py_controller;

use std::ffi::OsString;

use pyo3::exceptions::PySystemExit;
use pyo3::prelude::*;

pub use observation::Observation;
pub use py_controller::PyController;

/// Runs this process as one agent of a run, with `target` as its controller, and ends the
/// interpreter with the agent's exit code (0: the run ended; 1: it failed, the reason printed;
/// 2: bad input).
///
/// `target` is a function `step(obs)`, or an object with a method `step(obs)` and optionally
/// `init(params)`, called once with the scenario's `[controller.params]` before the first tick.
/// The command line is `sys.argv`, as the supervisor gives it.
#[pyfunction]
fn serve(py: Python<'_>, target: &Bound<'_, PyAny>) -> PyResult<()> {
    let controller = PyController::new(target)?;
    let argv: Vec<OsString> = py.import("sys")?.getattr("argv")?.extract()?;
    // Rust waits for the plant with the GIL released; `step` takes it back for its call.
    let code = py.detach(move || agent::serve_with_args(argv, controller));
    Err(PySystemExit::new_err(code))
}

#[pymodule]
fn formation_runtime(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(serve, m)?)?;
    m.add_class::<Observation>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
