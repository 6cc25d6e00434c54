//! Python binding of the tracker core: `affinetrack._core.CoreTracker`.
//!
//! validate → borrow the frame without copying → `py.detach` (GIL released) → pack the
//! outputs as NumPy arrays (conversions in `convert.rs`). Every method body runs inside
//! `guard`, so a panic surfaces as AffineTrackError. Errors by meaning: a bad frame raises FrameError, a bad config
//! ConfigError (both ValueErrors, from `affinetrack.errors`), other bad arguments
//! TypeError/ValueError; a rejected call leaves the tracker exactly as it was.

use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use crate::core::patch::GreyView;
use crate::py::convert::{self, config_from_dict, config_to_dict, describe, FrameFault};
use crate::py::errors::{config_error, frame_error, guard};
use crate::py::state;
use crate::track::{FrameSummary, MotionField, Tracker};

/// The frame borrowed, or TypeError (not an array, wrong dtype) / FrameError (not 2-D).
pub(crate) fn frame_from<'py>(obj: &Bound<'py, PyAny>) -> PyResult<convert::Frame<'py>> {
    let want = "frame must be a 2-D (H, W) numpy array of dtype uint8 or float32";
    convert::frame(obj).map_err(|fault| match fault {
        FrameFault::Borrow(e) => e,
        FrameFault::Shape => frame_error(obj.py(), format!("{want}; got {}", describe(obj))),
        FrameFault::Type => PyTypeError::new_err(format!("{want}; got {}", describe(obj))),
    })
}

/// The per-frame core. `CoreTracker(config: dict)`; `step(frame, corners, ego_motion)`
/// with frame a 2-D uint8 or float32 array (any strides; read in place, all values
/// finite, at least patch_size + 2 px each way, the same size as the stream's first frame
/// until `reset()`), corners an (n, 2) float64 array of (x, y) px inside the frame (any
/// strides), ego_motion (dx, dy) px, finite, |·| ≤ 1e6, background an optional (dx, dy)
/// px, the background's image motion measured this frame (`EgoMotion`), which the
/// background model then uses instead of its own estimate, field an optional (scale,
/// rotation, cx, cy): the background's motion field about (cx, cy) (`EgoMotion`'s
/// similarity; each track's background motion is background plus the field's offset at
/// the track, and with field_ego=True its ego-motion is ego_motion minus it); returns a dict (see
/// `affinetrack.FrameResult`). Raises TypeError for a wrong type or dtype, FrameError for
/// a bad frame, ValueError for bad corners or ego-motion; a rejected frame changes nothing.
///
/// `get_state()` / `set_state(state)` save and restore everything that carries over between
/// frames (a dict of NumPy arrays, see `rust/py/state.rs`); CoreTracker pickles through them.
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
            let cfg = config_from_dict(config).map_err(|m| config_error(py, m))?;
            let inner = Tracker::new(cfg)?;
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
        self.inner.state.store.len()
    }

    /// The config dict this core runs with.
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        config_to_dict(py, self.inner.cfg())
    }

    #[pyo3(signature = (frame, corners, ego_motion=(0.0, 0.0), background=None, field=None, field_ego=false, region=None))]
    #[allow(clippy::too_many_arguments)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        frame: &Bound<'py, PyAny>,
        corners: &Bound<'py, PyAny>,
        ego_motion: (f64, f64),
        background: Option<(f64, f64)>,
        field: Option<(f64, f64, f64, f64)>,
        field_ego: bool,
        region: Option<(f64, f64, f64, f64)>,
    ) -> PyResult<Bound<'py, PyDict>> {
        guard(|| {
            let frame = frame_from(frame)?;
            let pts = convert::corners(corners)?;
            let u = [ego_motion.0, ego_motion.1];
            let field = field.map(|f| MotionField {
                scale: f.0,
                rotation: f.1,
                centre: [f.2, f.3],
                on_ego: field_ego,
            });
            let arm = std::mem::take(&mut self.panic_next_step);
            let inner = &mut self.inner;
            let view: GreyView = frame.view();
            let summary = py.detach(|| {
                guard(|| {
                    if arm {
                        panic!("deliberate panic inside CoreTracker.step (test hook)");
                    }
                    let b = background.map(|b| [b.0, b.1]);
                    let r = region.map(|r| [r.0, r.1, r.2, r.3]);
                    Ok(inner.step_with_field(&view, &pts, u, b, field, r))
                })
            })??;
            pack(py, &self.inner, &summary)
        })
    }

    /// Everything that carries over to the next frame, as a dict of NumPy arrays and
    /// scalars (layout: `rust/py/state.rs`). `set_state` of it resumes exactly.
    fn get_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        guard(|| state::to_dict(py, &self.inner.snapshot()))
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
            let s = state::from_dict(d)?;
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
        guard(|| state::reduce_args(py, cls, &snap))
    }
}

fn pack<'py>(py: Python<'py>, t: &Tracker, s: &FrameSummary) -> PyResult<Bound<'py, PyDict>> {
    let st = &t.state.store;
    let n = st.len();
    let d = PyDict::new(py);
    d.set_item("ids", PyArray1::from_slice(py, &st.id))?;
    let xy: Vec<f64> = st.out.iter().flat_map(|z| [z[0], z[1]]).collect();
    d.set_item("xy", PyArray1::from_vec(py, xy).reshape([n, 2])?)?;
    let codes: Vec<u8> = st.state.iter().map(|&c| c as u8).collect();
    d.set_item("state", PyArray1::from_vec(py, codes))?;
    let members: Vec<u8> = st.member.iter().map(|&c| c as u8).collect();
    d.set_item("member", PyArray1::from_vec(py, members))?;
    // position uncertainty: sqrt of the mean of the filter's x and y variances (after this
    // frame's update or prediction), measurement_sigma for a track without a filter
    let sig0 = t.state.cfg.measurement_sigma;
    let sigma: Vec<f64> = (0..n)
        .map(|i| {
            if st.has_filter[i] {
                (0.5 * (st.p[i][(0, 0)] + st.p[i][(1, 1)])).max(0.0).sqrt()
            } else {
                sig0
            }
        })
        .collect();
    d.set_item("xy_sigma", PyArray1::from_vec(py, sigma))?;
    d.set_item("mode", s.mode as u8)?;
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
    d.set_item("n_searched", s.n_searched)?;
    d.set_item("n_refined", s.n_refined)?;
    d.set_item("n_new", s.n_new)?;
    d.set_item("n_predicted", s.n_predicted)?;
    d.set_item("n_tracks", s.n_tracks)?;
    d.set_item("rms_error", s.rms_error)?;
    d.set_item("basis_inliers", s.basis_inliers)?;
    d.set_item("basis_residual", s.basis_residual)?;
    d.set_item("structure_variance", s.structure_variance)?;
    d.set_item("gaze_speed", s.gaze_speed)?;
    Ok(d)
}
