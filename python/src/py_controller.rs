//! A Python `step` (and `init`) as the agent's [`Controller`].

use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use controller::{Controller, ControllerError, RunInfo};

use crate::convert;
use crate::observation::{Observation, Shape};

/// The controller of a Python agent: its `step` called once per tick with the one
/// [`Observation`] it is given, refilled in place.
pub struct PyController {
    step: Py<PyAny>,
    init: Option<Py<PyAny>>,
    params: Option<Py<PyDict>>,
    observation: Option<Py<Observation>>,
    /// The neighbour ids `observation` was made for (1-based).
    reads: Vec<usize>,
}

impl PyController {
    /// The controller of `target`: an object with a method `step` (and optionally `init`), or
    /// a function, which is then `step`.
    pub fn new(target: &Bound<'_, PyAny>) -> PyResult<Self> {
        let method = |name: &str| -> PyResult<Option<Py<PyAny>>> {
            match target.getattr_opt(name)? {
                Some(m) if m.is_callable() => Ok(Some(m.unbind())),
                Some(_) => Err(PyTypeError::new_err(format!(
                    "the controller's `{name}` is not callable"
                ))),
                None => Ok(None),
            }
        };
        let (step, init) = match method("step")? {
            Some(step) => (step, method("init")?),
            None if target.is_callable() => (target.clone().unbind(), None),
            None => {
                return Err(PyTypeError::new_err(format!(
                    "serve() takes a function step(obs) or an object with a method step(obs), \
                     not {}",
                    convert::repr(target)
                )));
            }
        };
        Ok(Self {
            step,
            init,
            params: None,
            observation: None,
            reads: Vec::new(),
        })
    }

    /// The observation for `shape`, made anew when there is none or it reads other agents.
    fn observation<'py>(
        &mut self,
        py: Python<'py>,
        shape: &Shape<'_>,
    ) -> PyResult<Bound<'py, Observation>> {
        if let Some(o) = &self.observation
            && self.reads == shape.neighbour_ids
        {
            return Ok(o.bind(py).clone());
        }
        let params = match &self.params {
            Some(p) => p.clone_ref(py),
            None => PyDict::new(py).unbind(),
        };
        let o = Bound::new(py, Observation::new(py, shape, params)?)?;
        self.observation = Some(o.clone().unbind());
        self.reads = shape.neighbour_ids.to_vec();
        Ok(o)
    }
}

impl Controller for PyController {
    fn init(&mut self, run: &RunInfo<'_>) -> Result<(), ControllerError> {
        Python::attach(|py| {
            let raised = |e: PyErr| ControllerError::Raised(convert::traceback(py, &e));
            let params = convert::params(py, run.params).map_err(raised)?;
            self.params = Some(params.clone().unbind());
            if let Some(init) = &self.init {
                init.bind(py).call1((params,)).map_err(raised)?;
            }
            self.observation(
                py,
                &Shape {
                    id: run.id,
                    n: run.n,
                    dt: run.dt,
                    neighbour_ids: run.neighbour_ids,
                },
            )
            .map_err(raised)?;
            Ok(())
        })
    }

    fn step(&mut self, obs: &controller::Observation<'_>) -> Result<[f64; 2], ControllerError> {
        Python::attach(|py| {
            let raised = |e: PyErr| ControllerError::Raised(convert::traceback(py, &e));
            let o = self
                .observation(
                    py,
                    &Shape {
                        id: obs.id,
                        n: obs.n,
                        dt: obs.dt,
                        neighbour_ids: obs.neighbour_ids,
                    },
                )
                .map_err(raised)?;
            o.try_borrow_mut()
                .map_err(|e| ControllerError::Failed(format!("cannot refill obs: {e}")))?
                .fill(py, obs)?;
            let u = self.step.bind(py).call1((o,)).map_err(raised)?;
            // The observation's arrays are numpy's: it is loaded.
            convert::command(&u, true)
        })
    }
}
