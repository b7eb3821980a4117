//! The `Observation` a Python `step` is handed: one object per agent process, its fields and
//! arrays refilled in place every tick.

use numpy::{PyArray1, PyArray2, PyArrayMethods as _};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use controller::ControllerError;

/// What the agent sees at one tick (`formation_runtime.Observation`).
///
/// The same object, and the same arrays, come back every tick with new contents: a `step`
/// that keeps `position` or `neighbours` past its return keeps a view that the next tick
/// overwrites (copy it to keep it).
#[pyclass(module = "formation_runtime")]
pub struct Observation {
    /// The tick (0 for the initial state).
    #[pyo3(get)]
    tick: u64,
    /// Simulated time of the tick, seconds.
    #[pyo3(get)]
    t: f64,
    /// The time step, seconds.
    #[pyo3(get)]
    dt: f64,
    /// This agent, 1-based.
    #[pyo3(get)]
    id: usize,
    /// The number of agents.
    #[pyo3(get)]
    n: usize,
    /// The scenario's `[controller.params]`.
    #[pyo3(get)]
    params: Py<PyDict>,
    /// This agent's position: float64, shape (2,).
    #[pyo3(get)]
    position: Py<PyArray1<f64>>,
    /// The neighbours it reads, 1-based, in the rows' order of `neighbours`.
    #[pyo3(get)]
    neighbour_ids: Py<PyTuple>,
    /// The neighbours' positions: float64, shape (k, 2).
    #[pyo3(get)]
    neighbours: Py<PyArray2<f64>>,
}

#[pymethods]
impl Observation {
    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        Ok(format!(
            "Observation(tick={}, t={}, id={}, n={}, position={}, neighbour_ids={}, neighbours={})",
            self.tick,
            self.t,
            self.id,
            self.n,
            self.position.bind(py).repr()?,
            self.neighbour_ids.bind(py).repr()?,
            self.neighbours.bind(py).repr()?,
        ))
    }
}

/// Who the agent is: what an [`Observation`] is made for.
pub struct Shape<'a> {
    pub id: usize,
    pub n: usize,
    pub dt: f64,
    pub neighbour_ids: &'a [usize],
}

impl Observation {
    /// A zeroed observation of `shape`, its arrays made once here.
    pub fn new(py: Python<'_>, shape: &Shape<'_>, params: Py<PyDict>) -> PyResult<Self> {
        let k = shape.neighbour_ids.len();
        Ok(Self {
            tick: 0,
            t: 0.0,
            dt: shape.dt,
            id: shape.id,
            n: shape.n,
            params,
            position: PyArray1::zeros(py, 2, false).unbind(),
            neighbour_ids: PyTuple::new(py, shape.neighbour_ids)?.unbind(),
            neighbours: PyArray2::zeros(py, [k, 2], false).unbind(),
        })
    }

    /// Fills it with `obs` in place: no Python object is made.
    pub fn fill(
        &mut self,
        py: Python<'_>,
        obs: &controller::Observation<'_>,
    ) -> Result<(), ControllerError> {
        self.tick = obs.tick;
        self.t = obs.t;
        self.dt = obs.dt;
        let unwritable = |what: &str, e: &dyn std::fmt::Display| {
            ControllerError::Failed(format!(
                "cannot refill obs.{what} (the controller made it read-only or kept a \
                 borrow of it): {e}"
            ))
        };
        let position = self.position.bind(py);
        let mut position = position
            .try_readwrite()
            .map_err(|e| unwritable("position", &e))?;
        position
            .as_slice_mut()
            .map_err(|e| unwritable("position", &e))?
            .copy_from_slice(&obs.position);
        let neighbours = self.neighbours.bind(py);
        let mut neighbours = neighbours
            .try_readwrite()
            .map_err(|e| unwritable("neighbours", &e))?;
        let rows = neighbours
            .as_slice_mut()
            .map_err(|e| unwritable("neighbours", &e))?;
        let from = obs.neighbours.as_flattened();
        if rows.len() != from.len() {
            return Err(ControllerError::Failed(format!(
                "obs.neighbours holds {} numbers, the tick has {}",
                rows.len(),
                from.len()
            )));
        }
        rows.copy_from_slice(from);
        Ok(())
    }
}
