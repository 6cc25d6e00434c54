//! [`TrackerState`] ⇄ a Python dict of NumPy arrays and scalars, for
//! `CoreTracker.get_state` / `set_state` and pickling.
//!
//! Layout (n tracks); version [`STATE_VERSION`]:
//!
//! ```text
//! version int · config dict (the CoreTracker config) · next_id, mode, rank, frame_index int
//! h_valid, gaze_valid bool · gaze (2,) · com (2,) · h (2, 4) float64
//! frame_shape (rows, cols) or None
//! one array per store column (the `columns!` table of rust/track/store.rs), n rows first:
//! id (n,) int64 · x (n, 4) · p (n, 4, 4) · pos (n, 2) · tmpl (n, side²) · hist (n, F, 2)
//! tmpl0 (n, side²; absent in a state saved before it: tmpl)
//! lk (n, (refine_window + 2)²; absent in a state saved before it: zeros)
//! bsum (n, 2; absent in a state saved before it: zeros) · ncc (n,; absent: zeros)
//! s (n, 3) · s_cov (n, 3, 3) · info (n, 3, 3) · ivec (n, 3) · out (n, 2) float64
//! has_filter, s_known (n,) bool · hits, seen, missed, s_count (n,) int64 · state (n,) uint8
//! ```
//! Reading accepts any array-like that NumPy casts *safely* to the dtype (int → float is
//! fine, float → int is not); a missing key, a wrong shape or an unsafe cast raises
//! ValueError naming the key, and the whole state is then checked by
//! [`TrackerState::validate`].

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use crate::config::Config;
use crate::error::TrackError;
use crate::py::convert::{
    array_dyn, config_from_dict, config_to_dict, values_from_py, values_to_numpy,
};
use crate::track::store::{Kind, Store, Values};
use crate::track::{Mode, TrackerState, STATE_VERSION};

// ─── Rust → Python ───────────────────────────────────────────────────────────

/// The state as a dict of NumPy arrays and Python scalars (layout in the module docs).
pub fn to_dict<'py>(py: Python<'py>, s: &TrackerState) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("version", STATE_VERSION)?;
    d.set_item("config", config_to_dict(py, &s.cfg)?)?;
    d.set_item("next_id", s.next_id)?;
    d.set_item("mode", s.mode as u8)?;
    d.set_item("rank", s.rank)?;
    d.set_item("frame_index", s.frame_index)?;
    d.set_item("h_valid", s.h_valid)?;
    d.set_item("gaze_valid", s.gaze.is_some())?;
    let gaze = s.gaze.unwrap_or([0.0; 2]).to_vec();
    d.set_item("gaze", array_dyn(py, gaze, &[2])?)?;
    d.set_item("com", array_dyn(py, s.com.to_vec(), &[2])?)?;
    let h: Vec<f64> = s.h.iter().flatten().copied().collect();
    d.set_item("h", array_dyn(py, h, &[2, 4])?)?;
    match s.frame_dim {
        Some((r, c)) => d.set_item("frame_shape", (r, c))?,
        None => d.set_item("frame_shape", py.None())?,
    }
    for col in s.store.to_columns(s.dims()) {
        d.set_item(col.name, values_to_numpy(py, col.values, &col.shape)?)?;
    }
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

/// Columns a state saved by an earlier release may lack (read as zeros).
const ADDED_LATER: [&str; 3] = ["lk", "bsum", "ncc"];

fn column(d: &Bound<'_, PyDict>, key: &str, kind: Kind, shape: &[usize]) -> PyResult<Values> {
    if key == "tmpl0" && !d.contains(key)? {
        // saved before the birth template existed: the current template stands for it
        return values_from_py(&item(d, "tmpl")?, "tmpl", kind, shape).map_err(bad);
    }
    if ADDED_LATER.contains(&key) && !d.contains(key)? {
        // saved before the column existed: zeros (no refinement template taken yet; no
        // background motion summed since the track was last seen)
        return Ok(Values::F64(vec![0.0; shape.iter().product()]));
    }
    values_from_py(&item(d, key)?, key, kind, shape).map_err(bad)
}

fn floats(d: &Bound<'_, PyDict>, key: &str, shape: &[usize]) -> PyResult<Vec<f64>> {
    match column(d, key, Kind::F64, shape)? {
        Values::F64(v) if v.len() == shape.iter().product::<usize>() => Ok(v),
        _ => Err(bad(format!("{key} must be a float64 array"))),
    }
}

/// A `TrackError` of the state as ValueError (its message without the kind prefix).
fn state_error(e: TrackError) -> PyErr {
    PyValueError::new_err(e.message().to_string())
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
    // a state saved before the sub-pixel refinement existed ran without it: it continues so
    let cfg_dict = &cfg_dict.copy()?;
    if !cfg_dict.contains("refine_window")? {
        cfg_dict.set_item("refine_window", 0usize)?;
        cfg_dict.set_item("refine_weight", Config::default().refine_weight)?;
    }
    // saved before the rank recheck or the coherence test: it continues with the defaults,
    // so that a tracker at the defaults can load it (as the Python loader)
    let d0 = Config::default();
    for (key, v) in [
        ("rank_recheck_residual", d0.rank_recheck_residual),
        ("coherence_px", d0.coherence_px),
        ("background_keep_px", d0.background_keep_px),
        ("robust_fit_residual", d0.robust_fit_residual),
        ("search_correlation_object", d0.search_correlation_object),
        ("refine_blend", d0.refine_blend),
    ] {
        if !cfg_dict.contains(key)? {
            cfg_dict.set_item(key, v)?;
        }
    }
    // saved before the search of new tracks: it continues with the default
    if !cfg_dict.contains("search_new_tracks")? {
        cfg_dict.set_item("search_new_tracks", d0.search_new_tracks)?;
    }
    // saved before the running-mean search template: it continues with the default (off)
    if !cfg_dict.contains("search_running_mean")? {
        cfg_dict.set_item("search_running_mean", d0.search_running_mean)?;
    }
    // saved before a refused alignment dropped a match: it continues with the default (on)
    if !cfg_dict.contains("refine_drop")? {
        cfg_dict.set_item("refine_drop", d0.refine_drop)?;
    }
    // saved before the wider window outside the object set: it continues with one window
    // (0 = refine_window; the refinement templates it saved have that side); without
    // refinement the window is unused: the default's (as the Python loader)
    if !cfg_dict.contains("refine_drop_window")? {
        let w: usize = cfg_dict
            .get_item("refine_window")?
            .map(|v| v.extract::<usize>())
            .transpose()?
            .unwrap_or(0);
        let rdw = if w == 0 { d0.refine_drop_window } else { 0 };
        cfg_dict.set_item("refine_drop_window", rdw)?;
    }
    let cfg = config_from_dict(cfg_dict).map_err(|e| bad(format!("config: {e}")))?;
    // shapes follow from the config, so check it before reading the arrays
    cfg.validate()
        .map_err(|e| bad(format!("config: {}", e.message())))?;
    let mut state = TrackerState::new(cfg);
    let n = item(d, "id")?
        .len()
        .map_err(|_| bad("id must be a 1-D int64 array".into()))?;
    let gaze_valid: bool = scalar(d, "gaze_valid")?;
    let gaze = floats(d, "gaze", &[2])?;
    let com = floats(d, "com", &[2])?;
    let h = floats(d, "h", &[2, 4])?;
    state.frame_dim = match d.get_item("frame_shape")? {
        None => None,
        Some(v) if v.is_none() => None,
        Some(v) => Some(
            v.extract::<(usize, usize)>()
                .map_err(|_| bad("frame_shape must be None or (rows, cols)".into()))?,
        ),
    };
    state.store = Store::from_columns(n, state.dims(), |key, kind, shape| {
        column(d, key, kind, shape)
    })
    .map_err(|e: PyErr| e)?;
    state.next_id = scalar(d, "next_id")?;
    let mode: u8 = scalar(d, "mode")?;
    state.mode = Mode::try_from(mode).map_err(|e| bad(e.to_string()))?;
    state.rank = scalar(d, "rank")?;
    state.gaze = gaze_valid.then(|| [gaze[0], gaze[1]]);
    state.com = [com[0], com[1]];
    state.h = [[h[0], h[1], h[2], h[3]], [h[4], h[5], h[6], h[7]]];
    state.h_valid = scalar(d, "h_valid")?;
    state.frame_index = scalar(d, "frame_index")?;
    state.validate().map_err(state_error)?;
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
