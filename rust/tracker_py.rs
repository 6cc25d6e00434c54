//! Python binding of the tracker core: `affinetrack._core.CoreTracker`.
//!
//! validate → borrow the frame without copying → `py.detach` (GIL released) → pack the
//! outputs as NumPy arrays. Panics are caught by `guard` and surface as AffineTrackError.

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::patch::GreyView;
use crate::pieces_py::guard;
use crate::tracker::{Config, FrameSummary, Tracker};

fn get<'py, T: FromPyObjectOwned<'py>>(d: &Bound<'py, PyDict>, key: &str) -> PyResult<T> {
    match d.get_item(key)? {
        Some(v) => v.extract::<T>().map_err(|e| {
            let e: PyErr = e.into();
            PyValueError::new_err(format!("config value {key}: {e}"))
        }),
        None => Err(PyValueError::new_err(format!("config is missing {key:?}"))),
    }
}

fn config_from_dict(d: &Bound<'_, PyDict>) -> PyResult<Config> {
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

/// The per-frame core. `CoreTracker(config: dict)`; `step(frame, corners, ego_motion)`
/// with frame a 2-D uint8 or float32 array (any strides; read in place), corners a
/// C-contiguous (n, 2) float64 array of (x, y) px, ego_motion (dx, dy) px; returns a dict
/// (see `affinetrack.FrameResult`). Raises ValueError/TypeError for bad input.
#[pyclass(module = "affinetrack._core")]
pub struct CoreTracker {
    inner: Tracker,
}

#[pymethods]
impl CoreTracker {
    #[new]
    fn new(config: &Bound<'_, PyDict>) -> PyResult<Self> {
        let cfg = config_from_dict(config)?;
        Ok(CoreTracker {
            inner: Tracker::new(cfg)?,
        })
    }

    fn reset(&mut self) {
        self.inner.reset();
    }

    /// Number of live tracks.
    fn __len__(&self) -> usize {
        self.inner.store.len()
    }

    #[pyo3(signature = (frame, corners, ego_motion=(0.0, 0.0)))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        frame: &Bound<'py, PyAny>,
        corners: &Bound<'py, PyAny>,
        ego_motion: (f64, f64),
    ) -> PyResult<Bound<'py, PyDict>> {
        let corners: PyReadonlyArray2<'py, f64> = corners.extract().map_err(|_| {
            PyTypeError::new_err("corners must be a 2-D float64 numpy array of shape (n, 2)")
        })?;
        if corners.shape()[1] != 2 {
            return Err(PyValueError::new_err(format!(
                "corners must have shape (n, 2); got {:?}",
                corners.shape()
            )));
        }
        let flat = corners.as_slice().map_err(|_| {
            PyValueError::new_err("corners must be C-contiguous (use numpy.ascontiguousarray)")
        })?;
        let pts: Vec<[f64; 2]> = flat.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
        let u = [ego_motion.0, ego_motion.1];
        let inner = &mut self.inner;
        let summary = if let Ok(a) = frame.extract::<PyReadonlyArray2<'py, u8>>() {
            let view = GreyView::U8(a.as_array());
            py.detach(|| guard(|| inner.step(&view, &pts, u).map_err(Into::into)))?
        } else if let Ok(a) = frame.extract::<PyReadonlyArray2<'py, f32>>() {
            let view = GreyView::F32(a.as_array());
            py.detach(|| guard(|| inner.step(&view, &pts, u).map_err(Into::into)))?
        } else {
            return Err(PyTypeError::new_err(
                "frame must be a 2-D numpy array of dtype uint8 or float32",
            ));
        };
        pack(py, &self.inner, &summary)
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
