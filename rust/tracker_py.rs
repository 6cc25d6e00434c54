//! Python binding of the tracker core: `affinetrack._core.CoreTracker`.
//!
//! validate → borrow the frame without copying → `py.detach` (GIL released) → pack the
//! outputs as NumPy arrays. Every method body runs inside `guard`, so a panic surfaces as
//! AffineTrackError. Errors by meaning: a bad frame raises FrameError, a bad config
//! ConfigError (both ValueErrors, from `affinetrack.errors`), other bad arguments
//! TypeError/ValueError; a rejected call leaves the tracker exactly as it was.

use numpy::{
    PyArray1, PyArray2, PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray2, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use crate::error::TrackError;
use crate::patch::GreyView;
use crate::pieces_py::guard;
use crate::py_errors::{config_error, frame_error, message};
use crate::state_py;
use crate::tracker::{Config, FrameSummary, Tracker};

fn get<'py, T: FromPyObjectOwned<'py>>(d: &Bound<'py, PyDict>, key: &str) -> PyResult<T> {
    let py = d.py();
    match d.get_item(key)? {
        Some(v) => v.extract::<T>().map_err(|e| {
            let e: PyErr = e.into();
            config_error(py, format!("config value {key}: {e}"))
        }),
        None => Err(config_error(py, format!("config is missing {key:?}"))),
    }
}

/// The core config from a dict (the keys of `TrackerConfig.core_dict()`); a missing key or
/// a value of the wrong type raises ConfigError naming it (ranges: `Config::validate`).
pub(crate) fn config_from_dict(d: &Bound<'_, PyDict>) -> PyResult<Config> {
    Ok(Config {
        patch_size: get(d, "patch_size")?,
        min_correlation: get(d, "min_correlation")?,
        measurement_sigma: get(d, "measurement_sigma")?,
        process_noise: get(d, "process_noise")?,
        gate_chi2: get(d, "gate_chi2")?,
        init_search_radius: get(d, "init_search_radius")?,
        max_search_radius: get(d, "max_search_radius")?,
        max_missed: get(d, "max_missed")?,
        max_missed_structured: get(d, "max_missed_structured")?,
        history_frames: get(d, "history_frames")?,
        min_affine_corners: get(d, "min_affine_corners")?,
        basis_corners: get(d, "basis_corners")?,
        min_basis_corners: get(d, "min_basis_corners")?,
        degenerate_ratio: get(d, "degenerate_ratio")?,
        max_affine_residual: get(d, "max_affine_residual")?,
        structure_gate_chi2: get(d, "structure_gate_chi2")?,
        max_force_radius: get(d, "max_force_radius")?,
        apply_structure: get(d, "apply_structure")?,
    })
}

/// What the caller passed, for messages: `float64 array of shape (3, 2)` or the type name.
fn describe(obj: &Bound<'_, PyAny>) -> String {
    match obj.cast::<PyUntypedArray>() {
        Ok(a) => {
            let dims: Vec<String> = a.shape().iter().map(|d| d.to_string()).collect();
            let comma = if dims.len() == 1 { "," } else { "" };
            format!("{} array of shape ({}{comma})", a.dtype(), dims.join(", "))
        }
        Err(_) => match obj.get_type().name() {
            Ok(name) => name.to_string(),
            Err(_) => "an object of unknown type".into(),
        },
    }
}

/// Corners as owned (x, y) pairs: a float64 (n, 2) array of any strides.
fn corners_from(obj: &Bound<'_, PyAny>) -> PyResult<Vec<[f64; 2]>> {
    let want = "corners must be a float64 numpy array of shape (n, 2)";
    let untyped = obj
        .cast::<PyUntypedArray>()
        .map_err(|_| PyTypeError::new_err(format!("{want}; got {}", describe(obj))))?;
    let Ok(arr) = obj.cast::<PyArray2<f64>>() else {
        return Err(if untyped.ndim() == 2 {
            PyTypeError::new_err(format!("{want}; got {}", describe(obj)))
        } else {
            PyValueError::new_err(format!("{want}; got {}", describe(obj)))
        });
    };
    if arr.shape()[1] != 2 {
        return Err(PyValueError::new_err(format!(
            "{want}; got {}",
            describe(obj)
        )));
    }
    let ro = arr
        .try_readonly()
        .map_err(|e| PyValueError::new_err(format!("corners cannot be read: {e}")))?;
    Ok(ro
        .as_array()
        .rows()
        .into_iter()
        .map(|r| [r[0], r[1]])
        .collect())
}

/// The frame as a borrowed grey view, or TypeError (not an array, wrong dtype) /
/// FrameError (not 2-D).
enum Frame<'py> {
    U8(PyReadonlyArray2<'py, u8>),
    F32(PyReadonlyArray2<'py, f32>),
}

fn frame_from<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Frame<'py>> {
    let py = obj.py();
    let want = "frame must be a 2-D (H, W) numpy array of dtype uint8 or float32";
    let untyped = obj
        .cast::<PyUntypedArray>()
        .map_err(|_| PyTypeError::new_err(format!("{want}; got {}", describe(obj))))?;
    let borrow =
        |e: numpy::BorrowError| PyValueError::new_err(format!("frame cannot be read: {e}"));
    if let Ok(a) = obj.cast::<PyArray2<u8>>() {
        return Ok(Frame::U8(a.try_readonly().map_err(borrow)?));
    }
    if let Ok(a) = obj.cast::<PyArray2<f32>>() {
        return Ok(Frame::F32(a.try_readonly().map_err(borrow)?));
    }
    let dtype_ok = {
        let dt = untyped.dtype();
        dt.is_equiv_to(&numpy::dtype::<u8>(py)) || dt.is_equiv_to(&numpy::dtype::<f32>(py))
    };
    if dtype_ok {
        Err(frame_error(py, format!("{want}; got {}", describe(obj))))
    } else {
        Err(PyTypeError::new_err(format!(
            "{want}; got {}",
            describe(obj)
        )))
    }
}

/// One step; on an input error also says whether the frame was at fault (re-checked only
/// on the error path, so a good frame is scanned once).
fn run(
    t: &mut Tracker,
    view: &GreyView,
    pts: &[[f64; 2]],
    u: [f64; 2],
) -> Result<FrameSummary, (TrackError, bool)> {
    t.step(view, pts, u).map_err(|e| {
        let frame_fault = matches!(e, TrackError::InvalidInput(_)) && t.check_frame(view).is_err();
        (e, frame_fault)
    })
}

/// The per-frame core. `CoreTracker(config: dict)`; `step(frame, corners, ego_motion)`
/// with frame a 2-D uint8 or float32 array (any strides; read in place, all values
/// finite, at least patch_size + 2 px each way, the same size as the stream's first frame
/// until `reset()`), corners an (n, 2) float64 array of (x, y) px inside the frame (any
/// strides), ego_motion (dx, dy) px, finite, |·| ≤ 1e6; returns a dict (see
/// `affinetrack.FrameResult`). Raises TypeError for a wrong type or dtype, FrameError for
/// a bad frame, ValueError for bad corners or ego-motion; a rejected frame changes nothing.
///
/// `get_state()` / `set_state(state)` save and restore everything that carries over between
/// frames (a dict of NumPy arrays, see `rust/state_py.rs`); CoreTracker pickles through them.
#[pyclass(module = "affinetrack._core")]
pub struct CoreTracker {
    inner: Tracker,
    /// Test hook: the next `step` panics inside its guarded, GIL-released section.
    panic_next_step: bool,
}

#[pymethods]
impl CoreTracker {
    #[new]
    fn new(py: Python<'_>, config: &Bound<'_, PyDict>) -> PyResult<Self> {
        guard(|| {
            let cfg = config_from_dict(config)?;
            let inner = Tracker::new(cfg).map_err(|e| config_error(py, message(&e).into()))?;
            Ok(CoreTracker {
                inner,
                panic_next_step: false,
            })
        })
    }

    /// Forget every track and the frame size: the next frame starts a new stream.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// Number of live tracks.
    fn __len__(&self) -> usize {
        self.inner.store.len()
    }

    /// The config dict this core runs with.
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        state_py::config_to_dict(py, &self.inner.cfg)
    }

    #[pyo3(signature = (frame, corners, ego_motion=(0.0, 0.0)))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        frame: &Bound<'py, PyAny>,
        corners: &Bound<'py, PyAny>,
        ego_motion: (f64, f64),
    ) -> PyResult<Bound<'py, PyDict>> {
        guard(|| {
            let frame = frame_from(frame)?;
            let pts = corners_from(corners)?;
            let u = [ego_motion.0, ego_motion.1];
            let arm = std::mem::take(&mut self.panic_next_step);
            let inner = &mut self.inner;
            let mut go = |view: GreyView| {
                py.detach(|| {
                    guard(|| {
                        if arm {
                            panic!("deliberate panic inside CoreTracker.step (test hook)");
                        }
                        Ok(run(inner, &view, &pts, u))
                    })
                })
            };
            let result = match &frame {
                Frame::U8(a) => go(GreyView::U8(a.as_array()))?,
                Frame::F32(a) => go(GreyView::F32(a.as_array()))?,
            };
            let summary = result.map_err(|(e, frame_fault)| match e {
                TrackError::InvalidInput(m) if frame_fault => frame_error(py, m),
                e => PyErr::from(e),
            })?;
            pack(py, &self.inner, &summary)
        })
    }

    /// Everything that carries over to the next frame, as a dict of NumPy arrays and
    /// scalars (layout: `rust/state_py.rs`). `set_state` of it resumes exactly.
    fn get_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        guard(|| state_py::to_dict(py, &self.inner.snapshot()))
    }

    /// Replace this tracker's state (and config) by `state` from `get_state`. The state is
    /// checked first (ValueError naming the bad key; the tracker is then unchanged).
    fn set_state(&mut self, state: &Bound<'_, PyAny>) -> PyResult<()> {
        guard(|| {
            let d = state.cast::<PyDict>().map_err(|_| {
                PyTypeError::new_err(format!(
                    "state must be a dict from CoreTracker.get_state(); got {}",
                    describe(state)
                ))
            })?;
            let s = state_py::from_dict(d)?;
            self.inner = Tracker::from_snapshot(s)?;
            self.panic_next_step = false;
            Ok(())
        })
    }

    /// Test hook: make the next `step` panic inside its guarded section (before the core
    /// runs, so the state is untouched); a test proves it arrives as AffineTrackError.
    fn _test_panic_next_step(&mut self) {
        self.panic_next_step = true;
    }

    fn __getstate__<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.get_state(py)
    }

    fn __setstate__(&mut self, state: &Bound<'_, PyAny>) -> PyResult<()> {
        self.set_state(state)
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyTuple>> {
        let py = slf.py();
        let cls = slf.get_type().into_any();
        let snap = slf.borrow().inner.snapshot();
        guard(|| state_py::reduce_args(py, cls, &snap))
    }
}

fn pack<'py>(py: Python<'py>, t: &Tracker, s: &FrameSummary) -> PyResult<Bound<'py, PyDict>> {
    let st = &t.store;
    let n = st.len();
    let d = PyDict::new(py);
    d.set_item("ids", PyArray1::from_slice(py, &st.id))?;
    let xy: Vec<f64> = st.out.iter().flat_map(|z| [z[0], z[1]]).collect();
    d.set_item("xy", PyArray1::from_vec(py, xy).reshape([n, 2])?)?;
    d.set_item("state", PyArray1::from_slice(py, &st.state))?;
    d.set_item("mode", s.mode)?;
    d.set_item("gaze", PyArray1::from_slice(py, &s.gaze))?;
    d.set_item("com", PyArray1::from_slice(py, &s.com))?;
    d.set_item(
        "h",
        PyArray2::from_vec2(py, &[s.h[0].to_vec(), s.h[1].to_vec()])?,
    )?;
    d.set_item("h_valid", s.h_valid)?;
    d.set_item("rank", s.rank)?;
    d.set_item("n_detected", s.n_detected)?;
    d.set_item("n_matched", s.n_matched)?;
    d.set_item("n_rejected", s.n_rejected)?;
    d.set_item("n_forced", s.n_forced)?;
    d.set_item("n_new", s.n_new)?;
    d.set_item("n_predicted", s.n_predicted)?;
    d.set_item("n_tracks", s.n_tracks)?;
    d.set_item("rms_error", s.rms_error)?;
    d.set_item("structure_variance", s.structure_variance)?;
    d.set_item("gaze_speed", s.gaze_speed)?;
    Ok(d)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<CoreTracker>()
}
