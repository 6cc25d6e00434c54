//! Python binding of the ego-motion estimator: `affinetrack._core.EgoMotion`.

use numpy::{PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::core::egomotion::{EgoEstimate, EgoMotion as Estimator, EgoParams, Level, Pyramid};
use crate::core::patch::GreyView;
use crate::py::convert::describe;
use crate::py::errors::{config_error, guard};
use crate::py::tracker::frame_from;

/// The camera's image motion between consecutive frames, from block matching on the
/// surround (`rust/core/egomotion.rs`). `EgoMotion(max_shift=96.0, n_blocks=32,
/// inlier_px=1.0, min_inliers=6)`; `estimate(frame, exclude=None)` with frame a 2-D uint8
/// or float32 array and exclude an optional (x0, y0, x1, y1) box (the fovea) returns a dict:
/// `motion` (dx, dy) px (the background's image motion at the centre of `exclude`, or of
/// the frame without it: a similarity of the block vectors evaluated there; the camera's
/// displacement is minus it), `global_motion` (the coarse global search's vector, the fallback when the blocks
/// disagree) and `has_global`, `confidence` (inlier fraction, 0 without an estimate),
/// `n_blocks`, `n_inliers`, `valid` (the blocks agreed), `scale`, `rotation` and `centre`
/// (the similarity's σ, ω per frame about centre (x, y) px: the background moves at p by
/// motion + σ (p − centre) + ω (p − centre)⊥, (x, y)⊥ = (−y, x); zeros without an estimate). The first frame, and a frame of another size than the last, has no estimate.
#[pyclass(module = "affinetrack._core")]
pub struct EgoMotion {
    inner: Estimator,
}

fn estimate_dict<'py>(py: Python<'py>, e: &EgoEstimate) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("motion", (e.motion[0], e.motion[1]))?;
    d.set_item("global_motion", (e.global_motion[0], e.global_motion[1]))?;
    d.set_item("has_global", e.has_global)?;
    d.set_item("confidence", e.confidence)?;
    d.set_item("n_blocks", e.n_blocks)?;
    d.set_item("n_inliers", e.n_inliers)?;
    d.set_item("valid", e.valid)?;
    d.set_item("scale", e.scale)?;
    d.set_item("rotation", e.rotation)?;
    d.set_item("centre", (e.centre[0], e.centre[1]))?;
    Ok(d)
}

fn check_box(b: Option<(f64, f64, f64, f64)>) -> PyResult<Option<[f64; 4]>> {
    match b {
        None => Ok(None),
        Some((x0, y0, x1, y1)) => {
            if ![x0, y0, x1, y1].iter().all(|v| v.is_finite()) || x1 < x0 || y1 < y0 {
                return Err(PyValueError::new_err(format!(
                    "exclude must be a finite (x0, y0, x1, y1) box with x0 <= x1, y0 <= y1; \
                     got ({x0}, {y0}, {x1}, {y1})"
                )));
            }
            Ok(Some([x0, y0, x1, y1]))
        }
    }
}

#[pymethods]
impl EgoMotion {
    #[new]
    #[pyo3(signature = (max_shift=96.0, n_blocks=32, inlier_px=1.0, min_inliers=6))]
    fn new(
        py: Python<'_>,
        max_shift: f64,
        n_blocks: usize,
        inlier_px: f64,
        min_inliers: usize,
    ) -> PyResult<Self> {
        let params = EgoParams {
            max_shift,
            n_blocks,
            inlier_px,
            min_inliers,
        };
        let inner =
            Estimator::new(params).map_err(|m| config_error(py, format!("EgoMotion: {m}")))?;
        Ok(EgoMotion { inner })
    }

    /// Forget the previous frame.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// Take back the last `estimate` (the tracker rejected that frame).
    fn undo(&mut self) {
        self.inner.undo();
    }

    #[pyo3(signature = (frame, exclude=None))]
    fn estimate<'py>(
        &mut self,
        py: Python<'py>,
        frame: &Bound<'py, PyAny>,
        exclude: Option<(f64, f64, f64, f64)>,
    ) -> PyResult<Bound<'py, PyDict>> {
        guard(|| {
            let frame = frame_from(frame)?;
            let ex = check_box(exclude)?;
            let view: GreyView = frame.view();
            if let GreyView::F32(a) = view {
                if let Some(v) = a.iter().find(|v| !v.is_finite()) {
                    return Err(crate::py::errors::frame_error(
                        py,
                        format!("frame contains non-finite values (e.g. {v})"),
                    ));
                }
            }
            let inner = &mut self.inner;
            let e = py.detach(|| inner.estimate(&view, ex));
            estimate_dict(py, &e)
        })
    }

    /// The estimator's parameters and its previous frame: `params` (dict), `stride` and
    /// `level1` (the previous frame's level 1, float32 (h, w)) or None, `vector` (dx, dy).
    fn get_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let p = &self.inner.params;
        let params = PyDict::new(py);
        params.set_item("max_shift", p.max_shift)?;
        params.set_item("n_blocks", p.n_blocks)?;
        params.set_item("inlier_px", p.inlier_px)?;
        params.set_item("min_inliers", p.min_inliers)?;
        d.set_item("params", params)?;
        match &self.inner.prev {
            Some(pyr) => {
                let l = &pyr.levels[0];
                let a = numpy::ndarray::Array2::from_shape_vec((l.h, l.w), l.data.clone())
                    .map_err(|e| PyValueError::new_err(e.to_string()))?;
                d.set_item("stride", pyr.stride)?;
                d.set_item("level1", PyArray2::from_owned_array(py, a))?;
            }
            None => {
                d.set_item("stride", py.None())?;
                d.set_item("level1", py.None())?;
            }
        }
        d.set_item(
            "vector",
            (self.inner.prev_vector[0], self.inner.prev_vector[1]),
        )?;
        Ok(d)
    }

    /// Restore `get_state()`'s dict (ValueError/TypeError naming what is wrong; the
    /// estimator is then unchanged).
    fn set_state(&mut self, py: Python<'_>, state: &Bound<'_, PyAny>) -> PyResult<()> {
        guard(|| {
            let d = state.cast::<PyDict>().map_err(|_| {
                PyTypeError::new_err(format!(
                    "state must be a dict from EgoMotion.get_state(); got {}",
                    describe(state)
                ))
            })?;
            let get = |k: &str| -> PyResult<Bound<'_, PyAny>> {
                d.get_item(k)?.ok_or_else(|| {
                    PyValueError::new_err(format!("ego-motion state: missing key {k:?}"))
                })
            };
            let pd = get("params")?;
            let pd = pd
                .cast::<PyDict>()
                .map_err(|_| PyValueError::new_err("ego-motion state: params must be a dict"))?;
            let pget = |k: &str| -> PyResult<Bound<'_, PyAny>> {
                pd.get_item(k)?.ok_or_else(|| {
                    PyValueError::new_err(format!("ego-motion state: params misses {k:?}"))
                })
            };
            let params = EgoParams {
                max_shift: pget("max_shift")?.extract()?,
                n_blocks: pget("n_blocks")?.extract()?,
                inlier_px: pget("inlier_px")?.extract()?,
                min_inliers: pget("min_inliers")?.extract()?,
            };
            let mut inner = Estimator::new(params)
                .map_err(|m| config_error(py, format!("ego-motion state: {m}")))?;
            let (vx, vy): (f64, f64) = get("vector")?.extract()?;
            if !(vx.is_finite() && vy.is_finite()) {
                return Err(PyValueError::new_err(
                    "ego-motion state: vector must be finite",
                ));
            }
            let stride = get("stride")?;
            let level1 = get("level1")?;
            if stride.is_none() != level1.is_none() {
                return Err(PyValueError::new_err(
                    "ego-motion state: stride and level1 are both None or both set",
                ));
            }
            if !stride.is_none() {
                let s: usize = stride.extract()?;
                if !s.is_power_of_two() {
                    return Err(PyValueError::new_err(format!(
                        "ego-motion state: stride must be a power of two; got {s}"
                    )));
                }
                let a: PyReadonlyArray2<f32> = level1.extract().map_err(|_| {
                    PyValueError::new_err("ego-motion state: level1 must be a 2-D float32 array")
                })?;
                let (h, w) = (a.shape()[0], a.shape()[1]);
                let data: Vec<f32> = a.as_array().iter().copied().collect();
                if !data.iter().all(|v| v.is_finite()) {
                    return Err(PyValueError::new_err(
                        "ego-motion state: level1 must be finite",
                    ));
                }
                let mut pyr = Pyramid {
                    stride: s,
                    ..Default::default()
                };
                pyr.levels[0] = Level { w, h, data };
                pyr.rebuild_upper();
                inner.prev = Some(pyr);
            }
            inner.prev_vector = [vx, vy];
            self.inner = inner;
            Ok(())
        })
    }
}
