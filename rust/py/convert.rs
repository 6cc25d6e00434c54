//! Every NumPy ⇄ Rust conversion of the bindings, in one place: shape and dtype checks
//! with messages naming the argument (`describe` says what was passed), owned copies of
//! small inputs, borrowed views of frames, and NumPy outputs in row order.

use nalgebra::{Matrix3, Matrix4, Vector4};
use numpy::{
    Element, PyArray1, PyArray2, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArray2,
    PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::config::Config;
use crate::core::patch::GreyView;
use crate::track::store::{Kind, Values};

// ─── conversion: Python → owned Rust data ────────────────────────────────────

/// A NumPy-style shape string: `(3,)`, `(4, 4)`, `()`.
pub(crate) fn shape_str(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// What the caller passed: `float32 with shape (3,)` for arrays, else the type name.
pub(crate) fn describe(obj: &Bound<'_, PyAny>) -> String {
    match obj.cast::<PyUntypedArray>() {
        Ok(arr) => format!("{} with shape {}", arr.dtype(), shape_str(arr.shape())),
        Err(_) => match obj.get_type().name() {
            Ok(name) => name.to_string(),
            Err(_) => "an object of unknown type".into(),
        },
    }
}

/// Copy a float64 array of the expected shape (`None` = any length on that axis)
/// into a row-major `Vec`, checking every entry is finite. `shape_desc` is the
/// shape for the message, e.g. `(2F, P)`. Returns the data and the shape.
pub(crate) fn f64_array(
    obj: &Bound<'_, PyAny>,
    name: &str,
    want: &[Option<usize>],
    shape_desc: &str,
) -> PyResult<(Vec<f64>, Vec<usize>)> {
    let bad = || {
        PyValueError::new_err(format!(
            "{name} must be a {}-D float64 array of shape {shape_desc}; got {}",
            want.len(),
            describe(obj)
        ))
    };
    let arr = obj.cast::<PyArrayDyn<f64>>().map_err(|_| bad())?;
    let shape = arr.shape().to_vec();
    let fits = shape.len() == want.len()
        && shape
            .iter()
            .zip(want)
            .all(|(&s, w)| w.is_none_or(|w| w == s));
    if !fits {
        return Err(bad());
    }
    let ro = arr
        .try_readonly()
        .map_err(|e| PyValueError::new_err(format!("{name} cannot be read: {e}")))?;
    // Logical (row-major) order whatever the strides.
    let data: Vec<f64> = ro.as_array().iter().copied().collect();
    if data.iter().any(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "{name} must contain only finite values"
        )));
    }
    Ok((data, shape))
}

/// A finite float scalar, with a message naming it.
pub(crate) fn finite(v: f64, name: &str) -> PyResult<f64> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(PyValueError::new_err(format!(
            "{name} must be finite; got {v}"
        )))
    }
}

pub(crate) fn at(v: &[f64], i: usize) -> f64 {
    v.get(i).copied().unwrap_or(0.0)
}

pub(crate) fn vec2(v: &[f64]) -> [f64; 2] {
    [at(v, 0), at(v, 1)]
}

pub(crate) fn vec4(v: &[f64]) -> Vector4<f64> {
    Vector4::from_fn(|i, _| at(v, i))
}

pub(crate) fn mat4(v: &[f64]) -> Matrix4<f64> {
    Matrix4::from_fn(|i, j| at(v, 4 * i + j))
}

pub(crate) fn mat3(v: &[f64]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| at(v, 3 * i + j))
}

// ─── conversion: Rust → NumPy ────────────────────────────────────────────────

pub(crate) fn array1<'py>(py: Python<'py>, v: Vec<f64>) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_vec(py, v)
}

/// A row-major `Vec` as a (rows, cols) array.
pub(crate) fn array2<'py>(
    py: Python<'py>,
    v: Vec<f64>,
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    PyArray1::from_vec(py, v).reshape([rows, cols])
}

/// A nalgebra matrix (column-major storage) as a NumPy array in row order.
pub(crate) fn matrix_to_numpy<'py, const R: usize, const C: usize>(
    py: Python<'py>,
    m: &nalgebra::SMatrix<f64, R, C>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let mut v = Vec::with_capacity(R * C);
    for i in 0..R {
        for j in 0..C {
            v.push(m[(i, j)]);
        }
    }
    array2(py, v, R, C)
}

pub(crate) type StateOut<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>);

pub(crate) fn state_to_numpy<'py>(
    py: Python<'py>,
    x: &Vector4<f64>,
    p: &Matrix4<f64>,
) -> PyResult<StateOut<'py>> {
    Ok((
        array1(py, x.iter().copied().collect()),
        matrix_to_numpy(py, p)?,
    ))
}

// ─── frames and corners ──────────────────────────────────────────────────────

/// A frame borrowed read-only from NumPy (uint8 or float32, 2-D, any strides).
pub(crate) enum Frame<'py> {
    U8(PyReadonlyArray2<'py, u8>),
    F32(PyReadonlyArray2<'py, f32>),
}

impl Frame<'_> {
    /// The frame as the core's grey view (no copy).
    pub(crate) fn view(&self) -> GreyView<'_> {
        match self {
            Frame::U8(a) => GreyView::U8(a.as_array()),
            Frame::F32(a) => GreyView::F32(a.as_array()),
        }
    }
}

/// What is wrong with an object passed as a frame.
pub(crate) enum FrameFault {
    /// Not a NumPy array, or an array of another dtype.
    Type,
    /// A uint8/float32 array that is not 2-D.
    Shape,
    /// A 2-D array that cannot be borrowed (e.g. mutably borrowed elsewhere).
    Borrow(PyErr),
}

/// Borrow `obj` as a frame.
pub(crate) fn frame<'py>(obj: &Bound<'py, PyAny>) -> Result<Frame<'py>, FrameFault> {
    let py = obj.py();
    let borrow = |e: numpy::BorrowError| {
        FrameFault::Borrow(PyValueError::new_err(format!("frame cannot be read: {e}")))
    };
    if let Ok(a) = obj.cast::<PyArray2<u8>>() {
        return a.try_readonly().map(Frame::U8).map_err(borrow);
    }
    if let Ok(a) = obj.cast::<PyArray2<f32>>() {
        return a.try_readonly().map(Frame::F32).map_err(borrow);
    }
    let Ok(untyped) = obj.cast::<PyUntypedArray>() else {
        return Err(FrameFault::Type);
    };
    let dt = untyped.dtype();
    if dt.is_equiv_to(&numpy::dtype::<u8>(py)) || dt.is_equiv_to(&numpy::dtype::<f32>(py)) {
        Err(FrameFault::Shape)
    } else {
        Err(FrameFault::Type)
    }
}

/// Corners as owned (x, y) pairs: a float64 (n, 2) array of any strides; TypeError for a
/// non-array or a 2-D array of another dtype, ValueError for another shape.
pub(crate) fn corners(obj: &Bound<'_, PyAny>) -> PyResult<Vec<[f64; 2]>> {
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

// ─── config ──────────────────────────────────────────────────────────────────

/// `d[key]` converted, or the message naming the key (the caller picks the exception).
fn get<'py, T: FromPyObjectOwned<'py>>(d: &Bound<'py, PyDict>, key: &str) -> Result<T, String> {
    match d.get_item(key) {
        Ok(Some(v)) => v.extract::<T>().map_err(|e| {
            let e: PyErr = e.into();
            format!("config value {key}: {e}")
        }),
        Ok(None) => Err(format!("config is missing {key:?}")),
        Err(e) => Err(format!("config value {key}: {e}")),
    }
}

macro_rules! config_fields {
    ($($field:ident),* $(,)?) => {
        /// The core config from a dict (the keys of `TrackerConfig.core_dict()`); a
        /// missing key or a value of the wrong type gives a message naming it (ranges:
        /// `Config::validate`).
        pub(crate) fn config_from_dict(d: &Bound<'_, PyDict>) -> Result<Config, String> {
            Ok(Config { $($field: get(d, stringify!($field))?,)* })
        }

        /// The config as a dict (the keys `CoreTracker(config)` reads).
        pub(crate) fn config_to_dict<'py>(py: Python<'py>, c: &Config) -> PyResult<Bound<'py, PyDict>> {
            let d = PyDict::new(py);
            $(d.set_item(stringify!($field), c.$field)?;)*
            Ok(d)
        }
    };
}

config_fields!(
    patch_size,
    min_correlation,
    measurement_sigma,
    process_noise,
    gate_chi2,
    init_search_radius,
    max_search_radius,
    max_missed,
    max_missed_structured,
    history_frames,
    min_affine_corners,
    basis_corners,
    min_basis_corners,
    degenerate_ratio,
    rank_recheck_residual,
    coherence_px,
    background_keep_px,
    robust_fit_residual,
    max_affine_residual,
    structure_gate_chi2,
    max_force_radius,
    admit_frames,
    admit_chi2,
    revoke_chi2,
    revoke_after,
    background_px,
    gaze_sigma,
    gaze_hull_px,
    search_radius,
    search_correlation,
    search_correlation_object,
    search_new_tracks,
    search_running_mean,
    match_distance_weight,
    max_tracks,
    apply_structure,
    refine_window,
    refine_weight,
    refine_blend,
    refine_drop,
    refine_drop_window,
);

// ─── typed columns (the state dict) ──────────────────────────────────────────

/// A flat row-major `Vec` as an array of the given shape.
pub(crate) fn array_dyn<'py, T: Element>(
    py: Python<'py>,
    v: Vec<T>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    PyArray1::from_vec(py, v).reshape(shape)
}

/// A column's values as a NumPy array of `shape`.
pub(crate) fn values_to_numpy<'py>(
    py: Python<'py>,
    v: Values,
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        Values::F64(v) => array_dyn(py, v, shape)?.into_any(),
        Values::I64(v) => array_dyn(py, v, shape)?.into_any(),
        Values::Bool(v) => array_dyn(py, v, shape)?.into_any(),
        Values::U8(v) => array_dyn(py, v, shape)?.into_any(),
    })
}

/// `obj` as a flat row-major `Vec<T>` of exactly `shape` (`np.asarray(obj).astype(dtype,
/// casting="safe")`, so no value is silently truncated); the message names `key`.
fn typed<'py, T: Element + Copy>(
    obj: &Bound<'py, PyAny>,
    key: &str,
    dtype: &str,
    shape: &[usize],
) -> Result<Vec<T>, String> {
    let py = obj.py();
    let kwargs = PyDict::new(py);
    let arr = kwargs
        .set_item("casting", "safe")
        .and_then(|_| py.import("numpy"))
        .and_then(|np| np.call_method1("asarray", (obj,)))
        .and_then(|a| a.call_method("astype", (dtype,), Some(&kwargs)))
        .map_err(|e| format!("{key} must be a {dtype} array: {e}"))?;
    let arr = arr
        .cast_into::<PyArrayDyn<T>>()
        .map_err(|_| format!("{key} must be a {dtype} array"))?;
    if arr.shape() != shape {
        return Err(format!(
            "{key} must have shape {shape:?}; got {:?}",
            arr.shape()
        ));
    }
    let ro = arr
        .try_readonly()
        .map_err(|e| format!("{key} cannot be read: {e}"))?;
    Ok(ro.as_array().iter().copied().collect())
}

/// `obj` as a column of `kind` and exactly `shape`, or the message naming `key`.
pub(crate) fn values_from_py(
    obj: &Bound<'_, PyAny>,
    key: &str,
    kind: Kind,
    shape: &[usize],
) -> Result<Values, String> {
    let dt = kind.dtype();
    Ok(match kind {
        Kind::F64 => Values::F64(typed(obj, key, dt, shape)?),
        Kind::I64 => Values::I64(typed(obj, key, dt, shape)?),
        Kind::Bool => Values::Bool(typed(obj, key, dt, shape)?),
        Kind::U8 => Values::U8(typed(obj, key, dt, shape)?),
    })
}
