//! Thin Python bindings of the core pieces (kalman, patch, factor, lstsq), for
//! parity tests against the NumPy reference and for experiments.
//!
//! Every binding: validate shapes and dtypes (a `ValueError` naming the argument,
//! the expected shape and what was passed) → copy the small inputs → compute
//! without the GIL (`py.detach`) → pack NumPy outputs; the whole body runs inside
//! [`guard`], so a panic becomes `AffineTrackError`. Arrays must be float64 of the
//! exact shape (any memory order); frames may be uint8 or float32 of any strides
//! and are read in place, not copied.

use nalgebra::{Matrix2, Vector3};
use numpy::{PyArray1, PyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::config::Config;
use crate::core::lstsq::BasisFit;
use crate::core::{factor, kalman, lstsq, patch};
use crate::py::convert::{
    self, array1, array2, at, describe, f64_array, finite, mat3, mat4, matrix_to_numpy, shape_str,
    state_to_numpy, vec2, vec4, FrameFault, StateOut,
};
use crate::py::errors::guard;
use crate::track::{gate, init};

/// Largest patch half-size accepted from Python (side 2049).
const MAX_HALF: usize = 1024;

// ─── kalman ──────────────────────────────────────────────────────────────────

/// Kalman time update: `x' = F x − (u, 0, 0)`, `P' = F P Fᵀ + Q(q)`.
///
/// x: (4,) float64 state (x, y, vx, vy); P: (4, 4) float64; q: acceleration
/// standard deviation (px/frame², ≥ 0); u: (2,) float64 ego-motion in px, or
/// None for zero. Returns new (x, P); the inputs are not modified.
#[pyfunction]
#[pyo3(signature = (x, p, q, u=None))]
fn kalman_predict<'py>(
    py: Python<'py>,
    x: &Bound<'py, PyAny>,
    p: &Bound<'py, PyAny>,
    q: f64,
    u: Option<&Bound<'py, PyAny>>,
) -> PyResult<StateOut<'py>> {
    guard(|| {
        let (xv, _) = f64_array(x, "x", &[Some(4)], "(4,)")?;
        let (pv, _) = f64_array(p, "P", &[Some(4), Some(4)], "(4, 4)")?;
        if !(q.is_finite() && q >= 0.0) {
            return Err(PyValueError::new_err(format!(
                "q must be a finite non-negative float; got {q}"
            )));
        }
        let u = match u {
            Some(u) => vec2(&f64_array(u, "u", &[Some(2)], "(2,)")?.0),
            None => [0.0, 0.0],
        };
        let (x, p) = py.detach(|| {
            let (mut x, mut p) = (vec4(&xv), mat4(&pv));
            kalman::predict(&mut x, &mut p, &kalman::process_noise(q), u);
            (x, p)
        });
        state_to_numpy(py, &x, &p)
    })
}

/// Kalman measurement update (Joseph form, then symmetrised).
///
/// x: (4,), P: (4, 4), z: (2,) float64 measured position in px; r: measurement
/// variance in px² (> 0). Returns new (x, P). Raises ValueError for bad input and
/// NumericalError when the innovation covariance is not positive definite.
#[pyfunction]
fn kalman_update<'py>(
    py: Python<'py>,
    x: &Bound<'py, PyAny>,
    p: &Bound<'py, PyAny>,
    z: &Bound<'py, PyAny>,
    r: f64,
) -> PyResult<StateOut<'py>> {
    guard(|| {
        let (xv, _) = f64_array(x, "x", &[Some(4)], "(4,)")?;
        let (pv, _) = f64_array(p, "P", &[Some(4), Some(4)], "(4, 4)")?;
        let z = vec2(&f64_array(z, "z", &[Some(2)], "(2,)")?.0);
        let (x, p) = py.detach(|| {
            let (mut x, mut p) = (vec4(&xv), mat4(&pv));
            kalman::update(&mut x, &mut p, z, r).map(|()| (x, p))
        })?;
        state_to_numpy(py, &x, &p)
    })
}

/// White-acceleration process noise Q (4, 4) for acceleration std q (px/frame²).
#[pyfunction]
fn process_noise<'py>(py: Python<'py>, q: f64) -> PyResult<Bound<'py, PyArray2<f64>>> {
    guard(|| {
        let q = finite(q, "q")?;
        matrix_to_numpy(py, &kalman::process_noise(q))
    })
}

/// Initial filter from two measurements: x = (z, z − z_prev + u), P as in
/// `kalman::init_from_two`. z_prev, z, u: (2,) float64; r: variance in px² (> 0).
#[pyfunction]
#[pyo3(signature = (z_prev, z, r, u=None))]
fn kalman_init_from_two<'py>(
    py: Python<'py>,
    z_prev: &Bound<'py, PyAny>,
    z: &Bound<'py, PyAny>,
    r: f64,
    u: Option<&Bound<'py, PyAny>>,
) -> PyResult<StateOut<'py>> {
    guard(|| {
        let z_prev = vec2(&f64_array(z_prev, "z_prev", &[Some(2)], "(2,)")?.0);
        let z = vec2(&f64_array(z, "z", &[Some(2)], "(2,)")?.0);
        let u = match u {
            Some(u) => vec2(&f64_array(u, "u", &[Some(2)], "(2,)")?.0),
            None => [0.0, 0.0],
        };
        if !(r.is_finite() && r > 0.0) {
            return Err(PyValueError::new_err(format!(
                "r must be a positive finite float; got {r}"
            )));
        }
        let (x, p) = kalman::init_from_two(z_prev, z, u, r);
        state_to_numpy(py, &x, &p)
    })
}

/// Squared Mahalanobis distance dᵀ S⁻¹ d, d = z − H x, S = H P Hᵀ + r I; None if
/// S is not positive definite.
#[pyfunction]
fn kalman_mahalanobis2(
    x: &Bound<'_, PyAny>,
    p: &Bound<'_, PyAny>,
    z: &Bound<'_, PyAny>,
    r: f64,
) -> PyResult<Option<f64>> {
    guard(|| {
        let (xv, _) = f64_array(x, "x", &[Some(4)], "(4,)")?;
        let (pv, _) = f64_array(p, "P", &[Some(4), Some(4)], "(4, 4)")?;
        let z = vec2(&f64_array(z, "z", &[Some(2)], "(2,)")?.0);
        let r = finite(r, "r")?;
        Ok(gate::mahalanobis2(&mat4(&pv), r, &vec4(&xv), z))
    })
}

// ─── patch ───────────────────────────────────────────────────────────────────

/// Normalised template patch around (x, y) of a grey frame.
///
/// frame: (H, W) uint8 or float32, any strides (read in place); x, y: position
/// in px (rounded to the nearest pixel); half: patch half-size (side 2·half+1).
/// Returns a (side²,) float64 array, zero-mean and unit-norm, row-major; or
/// None when the patch is flat.
#[pyfunction]
fn extract_patch<'py>(
    py: Python<'py>,
    frame: &Bound<'py, PyAny>,
    x: f64,
    y: f64,
    half: usize,
) -> PyResult<Option<Bound<'py, PyArray1<f64>>>> {
    guard(|| {
        let (x, y) = (finite(x, "x")?, finite(y, "y")?);
        if half > MAX_HALF {
            return Err(PyValueError::new_err(format!(
                "half must be at most {MAX_HALF}; got {half}"
            )));
        }
        let side = 2 * half + 1;
        let grey = convert::frame(frame).map_err(|fault| match fault {
            FrameFault::Borrow(e) => e,
            FrameFault::Type | FrameFault::Shape => PyValueError::new_err(format!(
                "frame must be a 2-D uint8 or float32 array of shape (H, W); got {}",
                describe(frame)
            )),
        })?;
        let mut out = vec![0.0; side * side];
        let view = grey.view();
        let ok = py.detach(|| patch::extract_normalised(&view, x, y, half, &mut out));
        Ok(ok.then(|| array1(py, out)))
    })
}

/// NCC of two normalised patches: Σ aᵢ bᵢ. a, b: 1-D float64 of equal length.
#[pyfunction]
fn ncc(a: &Bound<'_, PyAny>, b: &Bound<'_, PyAny>) -> PyResult<f64> {
    guard(|| {
        let (av, _) = f64_array(a, "a", &[None], "(n,)")?;
        let (bv, _) = f64_array(b, "b", &[None], "(n,)")?;
        if av.len() != bv.len() {
            return Err(PyValueError::new_err(format!(
                "a and b must have the same length; got {} and {}",
                av.len(),
                bv.len()
            )));
        }
        Ok(patch::ncc(&av, &bv))
    })
}

// ─── factor ──────────────────────────────────────────────────────────────────

/// W (2F, P) float64 as a row-major Vec with its rows and columns.
fn measurement_matrix(w: &Bound<'_, PyAny>) -> PyResult<(Vec<f64>, usize, usize)> {
    let (wv, shape) = f64_array(w, "W", &[None, None], "(2F, P)")?;
    let rows = shape.first().copied().unwrap_or(0);
    Ok((wv, rows, shape.get(1).copied().unwrap_or(0)))
}

/// Tomasi–Kanade factorisation of W (2F, P) float64 raw image coordinates, rows
/// x_f0, y_f0, x_f1, …
///
/// Returns a dict: singular_values (min(2F, P),), rank (2 or 3), motion (2F, 3),
/// structure (P, 3), centroid (2F,), residual_rms (float, px). Raises ValueError
/// for bad shapes or values and DegenerateError for rank < 2 data.
#[pyfunction]
#[pyo3(signature = (w, degenerate_ratio=2.0))]
fn factorize<'py>(
    py: Python<'py>,
    w: &Bound<'py, PyAny>,
    degenerate_ratio: f64,
) -> PyResult<Bound<'py, PyDict>> {
    guard(|| {
        let (wv, rows, cols) = measurement_matrix(w)?;
        let fz = py.detach(|| factor::factorize(&wv, rows, cols, degenerate_ratio))?;
        let d = PyDict::new(py);
        d.set_item("singular_values", array1(py, fz.singular_values))?;
        d.set_item("rank", fz.rank)?;
        d.set_item("motion", array2(py, fz.motion, rows, 3)?)?;
        d.set_item("structure", array2(py, fz.structure, cols, 3)?)?;
        d.set_item("centroid", array1(py, fz.centroid))?;
        d.set_item("residual_rms", fz.residual_rms)?;
        Ok(d)
    })
}

/// The initialisation's consensus search (rust/track/init.rs `consensus`) on W (2F, P)
/// float64 raw image coordinates whose columns are sorted by distance to the fixation
/// point (nearest first): the (P,) bool mask of the columns it keeps. Raises ValueError
/// for bad shapes or values and DegenerateError when W's factorisation fails.
#[pyfunction]
#[pyo3(signature = (w, degenerate_ratio=2.0, min_affine_corners=8, max_affine_residual=1.5))]
fn init_consensus<'py>(
    py: Python<'py>,
    w: &Bound<'py, PyAny>,
    degenerate_ratio: f64,
    min_affine_corners: usize,
    max_affine_residual: f64,
) -> PyResult<Bound<'py, PyArray1<bool>>> {
    guard(|| {
        let (wv, rows, cols) = measurement_matrix(w)?;
        if min_affine_corners < 4 {
            return Err(PyValueError::new_err(format!(
                "min_affine_corners must be >= 4; got {min_affine_corners}"
            )));
        }
        if !(max_affine_residual.is_finite() && max_affine_residual > 0.0) {
            return Err(PyValueError::new_err(format!(
                "max_affine_residual must be a finite number > 0; got {max_affine_residual}"
            )));
        }
        let cfg = Config {
            min_affine_corners,
            max_affine_residual,
            ..Config::default()
        };
        let mask = py.detach(|| init::consensus_of(&wv, rows, cols, &cfg, degenerate_ratio))?;
        Ok(PyArray1::from_vec(py, mask))
    })
}

// ─── lstsq ───────────────────────────────────────────────────────────────────

fn check_rank(rank: usize) -> PyResult<usize> {
    if rank == 2 || rank == 3 {
        Ok(rank)
    } else {
        Err(PyValueError::new_err(format!(
            "rank must be 2 or 3; got {rank}"
        )))
    }
}

/// Least-squares affine basis h with (x, y)ᵀ = h (α, β, γ, 1)ᵀ.
///
/// structure: (N, 3) float64 (γ ignored when rank 2); xy: (N, 2) float64 px.
/// Returns a dict: h (2, 4), cov (4, 4) = (AᵀA)⁻¹ embedded, sigma2 (px²), rms
/// (px). Raises DegenerateError when N < rank + 2 or the design is singular.
#[pyfunction]
#[pyo3(signature = (structure, xy, rank=3))]
fn fit_basis<'py>(
    py: Python<'py>,
    structure: &Bound<'py, PyAny>,
    xy: &Bound<'py, PyAny>,
    rank: usize,
) -> PyResult<Bound<'py, PyDict>> {
    guard(|| {
        let rank = check_rank(rank)?;
        let (sv, s_shape) = f64_array(structure, "structure", &[None, Some(3)], "(N, 3)")?;
        let (xv, x_shape) = f64_array(xy, "xy", &[None, Some(2)], "(N, 2)")?;
        if s_shape.first() != x_shape.first() {
            return Err(PyValueError::new_err(format!(
                "structure and xy must have the same number of rows; got {} and {}",
                shape_str(&s_shape),
                shape_str(&x_shape)
            )));
        }
        let s: Vec<[f64; 3]> = sv
            .chunks_exact(3)
            .map(|c| [at(c, 0), at(c, 1), at(c, 2)])
            .collect();
        let p: Vec<[f64; 2]> = xv.chunks_exact(2).map(vec2).collect();
        let fit = py.detach(|| lstsq::fit_basis(&s, &p, rank))?;
        let d = PyDict::new(py);
        d.set_item(
            "h",
            array2(py, fit.h.iter().flatten().copied().collect(), 2, 4)?,
        )?;
        d.set_item(
            "cov",
            array2(py, fit.cov.iter().flatten().copied().collect(), 4, 4)?,
        )?;
        d.set_item("sigma2", fit.sigma2)?;
        d.set_item("rms", fit.rms)?;
        Ok(d)
    })
}

/// Covariance (2, 2) of a corner's predicted position: sigma2·(aᵀ cov a)·I +
/// B Σ_s Bᵀ + r·I. h (2, 4), cov (4, 4), s (3,), s_cov (3, 3) float64.
#[pyfunction]
#[pyo3(signature = (h, cov, sigma2, s, s_cov, r, rank=3))]
#[allow(clippy::too_many_arguments)]
fn prediction_cov<'py>(
    py: Python<'py>,
    h: &Bound<'py, PyAny>,
    cov: &Bound<'py, PyAny>,
    sigma2: f64,
    s: &Bound<'py, PyAny>,
    s_cov: &Bound<'py, PyAny>,
    r: f64,
    rank: usize,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    guard(|| {
        let rank = check_rank(rank)?;
        let (hv, _) = f64_array(h, "h", &[Some(2), Some(4)], "(2, 4)")?;
        let (cv, _) = f64_array(cov, "cov", &[Some(4), Some(4)], "(4, 4)")?;
        let (sv, _) = f64_array(s, "s", &[Some(3)], "(3,)")?;
        let (scv, _) = f64_array(s_cov, "s_cov", &[Some(3), Some(3)], "(3, 3)")?;
        let fit = BasisFit {
            h: [
                [at(&hv, 0), at(&hv, 1), at(&hv, 2), at(&hv, 3)],
                [at(&hv, 4), at(&hv, 5), at(&hv, 6), at(&hv, 7)],
            ],
            cov: std::array::from_fn(|i| std::array::from_fn(|j| at(&cv, 4 * i + j))),
            sigma2: finite(sigma2, "sigma2")?,
            rms: 0.0,
        };
        let c: Matrix2<f64> = lstsq::prediction_cov(
            &fit,
            [at(&sv, 0), at(&sv, 1), at(&sv, 2)],
            &mat3(&scv),
            finite(r, "r")?,
            rank,
        );
        matrix_to_numpy(py, &c)
    })
}

type StructureOut<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>);

/// Solve a corner's structure normal equations info·s = vec (top-left rank ×
/// rank block). info (3, 3) symmetric, vec (3,) float64. Returns (s (3,),
/// cov (3, 3)) or None when info is not positive definite.
#[pyfunction]
#[pyo3(signature = (info, vec, rank=3))]
fn solve_structure<'py>(
    py: Python<'py>,
    info: &Bound<'py, PyAny>,
    vec: &Bound<'py, PyAny>,
    rank: usize,
) -> PyResult<Option<StructureOut<'py>>> {
    guard(|| {
        let rank = check_rank(rank)?;
        let (iv, _) = f64_array(info, "info", &[Some(3), Some(3)], "(3, 3)")?;
        let (vv, _) = f64_array(vec, "vec", &[Some(3)], "(3,)")?;
        let v = Vector3::new(at(&vv, 0), at(&vv, 1), at(&vv, 2));
        match lstsq::solve_structure(&mat3(&iv), &v, rank) {
            Some((s, c)) => Ok(Some((
                array1(py, s.iter().copied().collect()),
                matrix_to_numpy(py, &c)?,
            ))),
            None => Ok(None),
        }
    })
}

// ─── test hooks ──────────────────────────────────────────────────────────────

/// Panics inside `guard` on purpose: a test proves it arrives as AffineTrackError.
#[pyfunction(name = "_test_panic")]
fn test_panic() -> PyResult<()> {
    guard(|| -> PyResult<()> { panic!("deliberate panic from _test_panic") })
}

/// Register the piece functions on `_core`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(kalman_predict, m)?)?;
    m.add_function(wrap_pyfunction!(kalman_update, m)?)?;
    m.add_function(wrap_pyfunction!(process_noise, m)?)?;
    m.add_function(wrap_pyfunction!(kalman_init_from_two, m)?)?;
    m.add_function(wrap_pyfunction!(kalman_mahalanobis2, m)?)?;
    m.add_function(wrap_pyfunction!(extract_patch, m)?)?;
    m.add_function(wrap_pyfunction!(ncc, m)?)?;
    m.add_function(wrap_pyfunction!(factorize, m)?)?;
    m.add_function(wrap_pyfunction!(init_consensus, m)?)?;
    m.add_function(wrap_pyfunction!(fit_basis, m)?)?;
    m.add_function(wrap_pyfunction!(prediction_cov, m)?)?;
    m.add_function(wrap_pyfunction!(solve_structure, m)?)?;
    m.add_function(wrap_pyfunction!(test_panic, m)?)?;
    Ok(())
}
