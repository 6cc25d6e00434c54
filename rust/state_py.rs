//! [`TrackerState`] ⇄ a Python dict of NumPy arrays and scalars, for
//! `CoreTracker.get_state` / `set_state` and pickling.
//!
//! Layout (n tracks, side² = patch_size², F = history_frames); version 1:
//!
//! ```text
//! version int · config dict (the CoreTracker config) · next_id, mode, rank, frame_index int
//! h_valid, gaze_valid bool · gaze (2,) · com (2,) · h (2, 4) float64
//! frame_shape (rows, cols) or None
//! id (n,) int64 · x (n, 4) · p (n, 4, 4) · pos (n, 2) · tmpl (n, side²) · hist (n, F, 2)
//! s (n, 3) · s_cov (n, 3, 3) · info (n, 3, 3) · ivec (n, 3) · out (n, 2) float64
//! has_filter, s_known (n,) bool · hits, seen, missed, s_count (n,) int64 · state (n,) uint8
//! ```
//! Reading accepts any array-like that NumPy casts *safely* to the dtype (int → float is
//! fine, float → int is not); a missing key, a wrong shape or an unsafe cast raises
//! ValueError naming the key, and the whole state is then checked by
//! [`TrackerState::validate`].

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use numpy::{Element, PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use crate::state::{TrackerState, STATE_VERSION};
use crate::tracker::{Config, Store};

// ─── Rust → Python ───────────────────────────────────────────────────────────

/// The CoreTracker config as a dict (the keys `CoreTracker(config)` reads).
pub fn config_to_dict<'py>(py: Python<'py>, c: &Config) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("patch_size", c.patch_size)?;
    d.set_item("min_correlation", c.min_correlation)?;
    d.set_item("measurement_sigma", c.measurement_sigma)?;
    d.set_item("process_noise", c.process_noise)?;
    d.set_item("gate_chi2", c.gate_chi2)?;
    d.set_item("init_search_radius", c.init_search_radius)?;
    d.set_item("max_search_radius", c.max_search_radius)?;
    d.set_item("max_missed", c.max_missed)?;
    d.set_item("max_missed_structured", c.max_missed_structured)?;
    d.set_item("history_frames", c.history_frames)?;
    d.set_item("min_affine_corners", c.min_affine_corners)?;
    d.set_item("basis_corners", c.basis_corners)?;
    d.set_item("min_basis_corners", c.min_basis_corners)?;
    d.set_item("degenerate_ratio", c.degenerate_ratio)?;
    d.set_item("max_affine_residual", c.max_affine_residual)?;
    d.set_item("structure_gate_chi2", c.structure_gate_chi2)?;
    d.set_item("max_force_radius", c.max_force_radius)?;
    d.set_item("apply_structure", c.apply_structure)?;
    Ok(d)
}

/// A flat row-major `Vec` as an array of the given shape.
fn array<'py, T: Element>(
    py: Python<'py>,
    v: Vec<T>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    PyArray1::from_vec(py, v).reshape(shape)
}

fn rows4(v: &[Vector4<f64>]) -> Vec<f64> {
    v.iter().flat_map(|x| x.iter().copied()).collect()
}

fn rows3(v: &[Vector3<f64>]) -> Vec<f64> {
    v.iter().flat_map(|x| x.iter().copied()).collect()
}

/// Matrices in row-major order (nalgebra stores them column-major).
fn mats4(v: &[Matrix4<f64>]) -> Vec<f64> {
    v.iter()
        .flat_map(|m| (0..16).map(move |k| m[(k / 4, k % 4)]))
        .collect()
}

fn mats3(v: &[Matrix3<f64>]) -> Vec<f64> {
    v.iter()
        .flat_map(|m| (0..9).map(move |k| m[(k / 3, k % 3)]))
        .collect()
}

fn counts(v: &[u32]) -> Vec<i64> {
    v.iter().map(|&c| i64::from(c)).collect()
}

/// The state as a dict of NumPy arrays and Python scalars (layout in the module docs).
pub fn to_dict<'py>(py: Python<'py>, s: &TrackerState) -> PyResult<Bound<'py, PyDict>> {
    let st = &s.store;
    let n = st.id.len();
    let side2 = s.cfg.patch_size * s.cfg.patch_size;
    let f = s.cfg.history_frames;
    let d = PyDict::new(py);
    d.set_item("version", STATE_VERSION)?;
    d.set_item("config", config_to_dict(py, &s.cfg)?)?;
    d.set_item("next_id", s.next_id)?;
    d.set_item("mode", s.mode)?;
    d.set_item("rank", s.rank)?;
    d.set_item("frame_index", s.frame_index)?;
    d.set_item("h_valid", s.h_valid)?;
    d.set_item("gaze_valid", s.gaze.is_some())?;
    d.set_item(
        "gaze",
        array(py, s.gaze.unwrap_or([0.0; 2]).to_vec(), &[2])?,
    )?;
    d.set_item("com", array(py, s.com.to_vec(), &[2])?)?;
    let h: Vec<f64> = s.h.iter().flatten().copied().collect();
    d.set_item("h", array(py, h, &[2, 4])?)?;
    match s.frame_dim {
        Some((r, c)) => d.set_item("frame_shape", (r, c))?,
        None => d.set_item("frame_shape", py.None())?,
    }
    d.set_item("id", array(py, st.id.clone(), &[n])?)?;
    d.set_item("x", array(py, rows4(&st.x), &[n, 4])?)?;
    d.set_item("p", array(py, mats4(&st.p), &[n, 4, 4])?)?;
    d.set_item("has_filter", array(py, st.has_filter.clone(), &[n])?)?;
    let pos: Vec<f64> = st.pos.iter().flatten().copied().collect();
    d.set_item("pos", array(py, pos, &[n, 2])?)?;
    d.set_item("tmpl", array(py, st.tmpl.clone(), &[n, side2])?)?;
    d.set_item("hits", array(py, counts(&st.hits), &[n])?)?;
    d.set_item("seen", array(py, counts(&st.seen), &[n])?)?;
    d.set_item("missed", array(py, counts(&st.missed), &[n])?)?;
    let hist: Vec<f64> = st.hist.iter().flatten().copied().collect();
    d.set_item("hist", array(py, hist, &[n, f, 2])?)?;
    d.set_item("s_known", array(py, st.s_known.clone(), &[n])?)?;
    d.set_item("s", array(py, rows3(&st.s), &[n, 3])?)?;
    d.set_item("s_cov", array(py, mats3(&st.s_cov), &[n, 3, 3])?)?;
    d.set_item("info", array(py, mats3(&st.info), &[n, 3, 3])?)?;
    d.set_item("ivec", array(py, rows3(&st.ivec), &[n, 3])?)?;
    d.set_item("s_count", array(py, counts(&st.s_count), &[n])?)?;
    d.set_item("state", array(py, st.state.clone(), &[n])?)?;
    let out: Vec<f64> = st.out.iter().flatten().copied().collect();
    d.set_item("out", array(py, out, &[n, 2])?)?;
    Ok(d)
}

// ─── Python → Rust ───────────────────────────────────────────────────────────

fn bad(msg: String) -> PyErr {
    PyValueError::new_err(format!("tracker state: {msg}"))
}

fn item<'py>(d: &Bound<'py, PyDict>, key: &str) -> PyResult<Bound<'py, PyAny>> {
    d.get_item(key)?
        .ok_or_else(|| bad(format!("missing key {key:?}")))
}

fn scalar<'py, T: FromPyObjectOwned<'py>>(d: &Bound<'py, PyDict>, key: &str) -> PyResult<T> {
    item(d, key)?
        .extract::<T>()
        .map_err(|e| bad(format!("{key}: {}", Into::<PyErr>::into(e))))
}

/// `d[key]` as a flat row-major `Vec<T>` of exactly `shape` (`np.asarray(v).astype(dtype,
/// casting="safe")`, so no value is silently truncated).
fn values<'py, T: Element + Copy>(
    d: &Bound<'py, PyDict>,
    key: &str,
    dtype: &str,
    shape: &[usize],
) -> PyResult<Vec<T>> {
    let py = d.py();
    let obj = item(d, key)?;
    let np = py.import("numpy")?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("casting", "safe")?;
    let arr = np
        .call_method1("asarray", (obj,))
        .and_then(|a| a.call_method("astype", (dtype,), Some(&kwargs)))
        .map_err(|e| bad(format!("{key} must be a {dtype} array: {e}")))?;
    let arr = arr
        .cast_into::<PyArrayDyn<T>>()
        .map_err(|_| bad(format!("{key} must be a {dtype} array")))?;
    if arr.shape() != shape {
        return Err(bad(format!(
            "{key} must have shape {shape:?}; got {:?}",
            arr.shape()
        )));
    }
    let ro = arr
        .try_readonly()
        .map_err(|e| bad(format!("{key} cannot be read: {e}")))?;
    Ok(ro.as_array().iter().copied().collect())
}

fn pairs(v: &[f64]) -> Vec<[f64; 2]> {
    v.chunks_exact(2).map(|c| [c[0], c[1]]).collect()
}

fn to_counts(v: Vec<i64>, key: &str) -> PyResult<Vec<u32>> {
    v.into_iter()
        .map(|c| u32::try_from(c).map_err(|_| bad(format!("{key} must be in [0, 2^32); got {c}"))))
        .collect()
}

/// Parse and validate a state dict (layout in the module docs).
pub fn from_dict(d: &Bound<'_, PyDict>) -> PyResult<TrackerState> {
    let version: i64 = scalar(d, "version")?;
    if version != STATE_VERSION {
        return Err(bad(format!(
            "version {version} is not supported (this build reads version {STATE_VERSION})"
        )));
    }
    let cfg_obj = item(d, "config")?;
    let cfg_dict = cfg_obj
        .cast::<PyDict>()
        .map_err(|_| bad("config must be a dict".into()))?;
    let cfg =
        crate::tracker_py::config_from_dict(cfg_dict).map_err(|e| bad(format!("config: {e}")))?;
    // shapes follow from the config, so check it before reading the arrays
    cfg.validate()
        .map_err(|e| bad(format!("config: {}", crate::py_errors::message(&e))))?;
    let side2 = cfg.patch_size * cfg.patch_size;
    let f = cfg.history_frames;

    let id: Vec<i64> = {
        let obj = item(d, "id")?;
        let n = obj
            .len()
            .map_err(|_| bad("id must be a 1-D int64 array".into()))?;
        values(d, "id", "int64", &[n])?
    };
    let n = id.len();
    let gaze_valid: bool = scalar(d, "gaze_valid")?;
    let gaze = values::<f64>(d, "gaze", "float64", &[2])?;
    let com = values::<f64>(d, "com", "float64", &[2])?;
    let h = values::<f64>(d, "h", "float64", &[2, 4])?;
    let frame_dim = match d.get_item("frame_shape")? {
        None => None,
        Some(v) if v.is_none() => None,
        Some(v) => Some(
            v.extract::<(usize, usize)>()
                .map_err(|_| bad("frame_shape must be None or (rows, cols)".into()))?,
        ),
    };

    let x = values::<f64>(d, "x", "float64", &[n, 4])?;
    let p = values::<f64>(d, "p", "float64", &[n, 4, 4])?;
    let s = values::<f64>(d, "s", "float64", &[n, 3])?;
    let s_cov = values::<f64>(d, "s_cov", "float64", &[n, 3, 3])?;
    let info = values::<f64>(d, "info", "float64", &[n, 3, 3])?;
    let ivec = values::<f64>(d, "ivec", "float64", &[n, 3])?;
    let store = Store {
        id,
        x: x.chunks_exact(4).map(Vector4::from_row_slice).collect(),
        p: p.chunks_exact(16).map(Matrix4::from_row_slice).collect(),
        has_filter: values(d, "has_filter", "bool", &[n])?,
        pos: pairs(&values::<f64>(d, "pos", "float64", &[n, 2])?),
        tmpl: values(d, "tmpl", "float64", &[n, side2])?,
        hits: to_counts(values(d, "hits", "int64", &[n])?, "hits")?,
        seen: to_counts(values(d, "seen", "int64", &[n])?, "seen")?,
        missed: to_counts(values(d, "missed", "int64", &[n])?, "missed")?,
        hist: pairs(&values::<f64>(d, "hist", "float64", &[n, f, 2])?),
        s_known: values(d, "s_known", "bool", &[n])?,
        s: s.chunks_exact(3).map(Vector3::from_row_slice).collect(),
        s_cov: s_cov.chunks_exact(9).map(Matrix3::from_row_slice).collect(),
        info: info.chunks_exact(9).map(Matrix3::from_row_slice).collect(),
        ivec: ivec.chunks_exact(3).map(Vector3::from_row_slice).collect(),
        s_count: to_counts(values(d, "s_count", "int64", &[n])?, "s_count")?,
        state: values(d, "state", "uint8", &[n])?,
        out: pairs(&values::<f64>(d, "out", "float64", &[n, 2])?),
    };
    let state = TrackerState {
        cfg,
        store,
        next_id: scalar(d, "next_id")?,
        mode: scalar(d, "mode")?,
        rank: scalar(d, "rank")?,
        gaze: gaze_valid.then(|| [gaze[0], gaze[1]]),
        com: [com[0], com[1]],
        h: [[h[0], h[1], h[2], h[3]], [h[4], h[5], h[6], h[7]]],
        h_valid: scalar(d, "h_valid")?,
        frame_index: scalar(d, "frame_index")?,
        frame_dim,
    };
    state
        .validate()
        .map_err(|e| PyValueError::new_err(crate::py_errors::message(&e).to_string()))?;
    Ok(state)
}

/// `(cls, (config,), state)` for `__reduce__`.
pub fn reduce_args<'py>(
    py: Python<'py>,
    cls: Bound<'py, PyAny>,
    s: &TrackerState,
) -> PyResult<Bound<'py, PyTuple>> {
    let args = PyTuple::new(py, [config_to_dict(py, &s.cfg)?])?;
    PyTuple::new(py, [cls, args.into_any(), to_dict(py, s)?.into_any()])
}
