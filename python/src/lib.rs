//! `peg_cell._core`: the cell environment ([`offboard::env::Env`]) for Python. The Gymnasium
//! class around it is `peg_cell/env.py`; this module only moves values across.
//!
//! Every call checks what it is given and raises a Python exception: `ValueError` for a bad
//! argument (an action of the wrong width or with a NaN, an unknown orientation), `PegCellError`
//! (a `RuntimeError`) for a step taken out of order or a failure of the rig. Nothing here panics
//! on input, and the lock around the environment is never held across Python code.

use std::path::PathBuf;
use std::sync::Mutex;

use offboard::Error;
use offboard::env::{ACTION_WIDTH, Env, StepError, Transition};
use offboard::features::{FEATURES, STACKED};
use offboard::rewards::{Task, shaped};
use offboard::rig::RigConfig;
use protocol::link::{EndReason, OrientationRequest};
use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use rt_controller::ControllerConfig;
use sim_target::CellConfig;

create_exception!(_core, PegCellError, PyRuntimeError, "The cell could not do what was asked.");

/// An `offboard` error as the Python exception a caller can act on.
fn to_python(error: Error) -> PyErr {
    match error {
        Error::Step(e @ (StepError::Width(_) | StepError::NotFinite { .. })) => PyValueError::new_err(e.to_string()),
        other => PegCellError::new_err(other.to_string()),
    }
}

/// The orientation named by `name`.
fn orientation(name: &str) -> PyResult<OrientationRequest> {
    match name {
        "random" => Ok(OrientationRequest::Random),
        "right" => Ok(OrientationRequest::Right),
        "wrong" => Ok(OrientationRequest::Wrong),
        other => {
            Err(PyValueError::new_err(format!("orientation must be \"random\", \"right\" or \"wrong\", not {other:?}")))
        }
    }
}

/// Why the controller ended an episode, as a short name.
fn end_name(reason: EndReason) -> String {
    match reason {
        EndReason::Steps => "steps".into(),
        EndReason::WrenchLimit => "wrench_limit".into(),
        EndReason::Watchdog => "watchdog".into(),
        EndReason::Fault(source) => format!("fault: {source:?}"),
        EndReason::Stopped => "stopped".into(),
    }
}

/// A transition as a dict: `tick`, `features` (this tick's), `stacked` (the last three
/// ticks'), `rewards` (one per task, in `TASKS` order), `shaped`, `success`, `end` (None or
/// why the controller ended the episode), `terminated`, `truncated`.
fn to_dict<'py>(py: Python<'py>, t: &Transition) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("tick", t.tick)?;
    d.set_item("features", t.features.to_vec())?;
    d.set_item("stacked", t.stacked.clone())?;
    d.set_item("rewards", t.rewards.to_vec())?;
    d.set_item("shaped", shaped(&t.rewards))?;
    d.set_item("success", t.success)?;
    d.set_item("end", t.end.map(end_name))?;
    d.set_item("terminated", t.terminated())?;
    d.set_item("truncated", t.truncated())?;
    Ok(d)
}

/// The simulated cell and its real controller, stepped one 50 ms control tick at a time.
#[pyclass(module = "peg_cell._core")]
struct Cell {
    env: Mutex<Env>,
    episode_ticks: u32,
}

impl Cell {
    /// Runs `f` on the environment without holding the interpreter, so other Python threads run.
    fn with_env<T: Send>(&self, py: Python<'_>, f: impl FnOnce(&mut Env) -> Result<T, Error> + Send) -> PyResult<T> {
        py.detach(|| {
            let mut env = self.env.lock().map_err(|_| Error::Link("an earlier call failed part way".into()))?;
            f(&mut env)
        })
        .map_err(to_python)
    }
}

#[pymethods]
impl Cell {
    /// A cell with the default configuration, or with the controller's limits, thresholds and
    /// deadlines from a TOML file (`peg config --default` writes one), and the simulated cell's
    /// physics, layout, arm, gripper, sensor and peg from another (missing keys take their
    /// defaults). Both are validated before anything moves.
    #[new]
    #[pyo3(signature = (controller_config=None, cell_config=None))]
    fn new(controller_config: Option<PathBuf>, cell_config: Option<PathBuf>) -> PyResult<Self> {
        let bad_file = |e: &dyn std::fmt::Display| PyValueError::new_err(e.to_string());
        let controller =
            ControllerConfig::from_file_or_default(controller_config.as_deref()).map_err(|e| bad_file(&e))?;
        let cell = match cell_config {
            Some(path) => CellConfig::from_file(&path).map_err(|e| bad_file(&e))?,
            None => CellConfig::default(),
        };
        let episode_ticks = controller.episode_ticks;
        let config = RigConfig { controller, cell, ..RigConfig::default() };
        let env = Env::new(&config).map_err(to_python)?;
        Ok(Self { env: Mutex::new(env), episode_ticks })
    }

    /// Control ticks in a full episode (the controller ends the episode after as many actions).
    #[getter]
    fn episode_ticks(&self) -> u32 {
        self.episode_ticks
    }

    /// Starts an episode from `seed` with the tip `orientation` ("random", "right" or "wrong"),
    /// stopping any episode still running; returns its first transition.
    fn reset<'py>(&self, py: Python<'py>, seed: u32, orientation: &str) -> PyResult<Bound<'py, PyDict>> {
        let orientation = self::orientation(orientation)?;
        let transition = self.with_env(py, |env| env.reset(seed, orientation))?;
        to_dict(py, &transition)
    }

    /// Applies a 5-value action in [−1, 1] (clipped to it) for one tick.
    fn step<'py>(&self, py: Python<'py>, action: Vec<f32>) -> PyResult<Bound<'py, PyDict>> {
        let transition = self.with_env(py, |env| env.step(&action))?;
        to_dict(py, &transition)
    }

    /// The cell as it is now, drawn: `(height, width, rgb_bytes)`.
    fn render<'py>(&self, py: Python<'py>) -> PyResult<(u32, u32, Bound<'py, PyBytes>)> {
        let (height, width, rgb) = self.with_env(py, |env| {
            let pixmap = offboard::frames::draw(env.cell()).ok_or_else(|| Error::Plot("no canvas".into()))?;
            // The canvas is opaque, so its premultiplied RGBA is plain RGBA: drop the alpha.
            let rgb: Vec<u8> = pixmap.data().chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
            Ok((pixmap.height(), pixmap.width(), rgb))
        })?;
        Ok((height, width, PyBytes::new(py, &rgb)))
    }
}

/// The module: the `Cell` class, `PegCellError`, and the sizes and names the wrapper needs.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Cell>()?;
    m.add("PegCellError", m.py().get_type::<PegCellError>())?;
    m.add("FEATURES", FEATURES)?;
    m.add("STACKED", STACKED)?;
    m.add("ACTION_WIDTH", ACTION_WIDTH)?;
    m.add("TASKS", Task::ALL.map(Task::name).to_vec())?;
    Ok(())
}
