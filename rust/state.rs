//! A tracker's complete state as plain data, to save a run and resume it exactly.
//!
//! [`TrackerState`] holds everything that carries over from one frame to the next: the
//! configuration, the track store and the per-stream scalars (mode, rank, gaze, basis,
//! counters, frame size). The per-frame scratch buffers are not part of it: every step
//! clears them before use, so a tracker restored from a snapshot gives bit-identical
//! results to the one it was taken from. [`TrackerState::validate`] checks a state that
//! came from outside (a file, Python) so that a restored tracker can never index out of
//! bounds or start from values the algorithm cannot produce.

use nalgebra::Cholesky;

use crate::error::TrackError;
use crate::tracker::{Config, Store, Tracker, AFFINE, KALMAN, PREDICTED};

/// Version of the state layout; bumped when a field is added or changes meaning.
pub const STATE_VERSION: i64 = 1;

/// Everything a [`Tracker`] carries from frame to frame.
#[derive(Clone, Debug)]
pub struct TrackerState {
    pub cfg: Config,
    pub store: Store,
    pub next_id: i64,
    pub mode: u8,
    pub rank: usize,
    pub gaze: Option<[f64; 2]>,
    pub com: [f64; 2],
    pub h: [[f64; 4]; 2],
    pub h_valid: bool,
    pub frame_index: i64,
    pub frame_dim: Option<(usize, usize)>,
}

fn invalid(msg: String) -> TrackError {
    TrackError::InvalidInput(format!("tracker state: {msg}"))
}

fn all_finite<'a>(it: impl IntoIterator<Item = &'a f64>) -> bool {
    it.into_iter().all(|v| v.is_finite())
}

impl TrackerState {
    /// Number of tracks in the store.
    pub fn n_tracks(&self) -> usize {
        self.store.id.len()
    }

    /// Check the state is one a tracker can continue from: a valid config; every store
    /// column with one entry per track (`tmpl` patch_size² and `hist` history_frames per
    /// track); ids strictly increasing, ≥ 0 and below `next_id`; mode, rank and states in
    /// range; every number finite; the covariance of each filtered track symmetric
    /// positive definite; a frame size of at least 1 × 1.
    pub fn validate(&self) -> Result<(), TrackError> {
        self.cfg
            .validate()
            .map_err(|e| invalid(format!("config: {e}")))?;
        let st = &self.store;
        let n = st.id.len();
        let lens = [
            ("x", st.x.len()),
            ("p", st.p.len()),
            ("has_filter", st.has_filter.len()),
            ("pos", st.pos.len()),
            ("hits", st.hits.len()),
            ("seen", st.seen.len()),
            ("missed", st.missed.len()),
            ("s_known", st.s_known.len()),
            ("s", st.s.len()),
            ("s_cov", st.s_cov.len()),
            ("info", st.info.len()),
            ("ivec", st.ivec.len()),
            ("s_count", st.s_count.len()),
            ("state", st.state.len()),
            ("out", st.out.len()),
        ];
        for (name, len) in lens {
            if len != n {
                return Err(invalid(format!(
                    "{name} has {len} rows but there are {n} tracks (id)"
                )));
            }
        }
        let side2 = self.cfg.patch_size * self.cfg.patch_size;
        if st.tmpl.len() != n * side2 {
            return Err(invalid(format!(
                "tmpl must hold {n} x {side2} values (patch_size²); got {}",
                st.tmpl.len()
            )));
        }
        let f = self.cfg.history_frames;
        if st.hist.len() != n * f {
            return Err(invalid(format!(
                "hist must hold {n} x {f} positions (history_frames); got {}",
                st.hist.len()
            )));
        }
        if self.next_id < 0 {
            return Err(invalid(format!(
                "next_id must be >= 0; got {}",
                self.next_id
            )));
        }
        for k in 0..n {
            let id = st.id[k];
            if id < 0 || id >= self.next_id {
                return Err(invalid(format!(
                    "track id {id} must lie in [0, next_id = {})",
                    self.next_id
                )));
            }
            if k > 0 && id <= st.id[k - 1] {
                return Err(invalid(format!(
                    "track ids must be strictly increasing; {} is followed by {id}",
                    st.id[k - 1]
                )));
            }
        }
        if self.mode != KALMAN && self.mode != AFFINE {
            return Err(invalid(format!(
                "mode must be {KALMAN} (kalman) or {AFFINE} (affine); got {}",
                self.mode
            )));
        }
        if self.rank != 2 && self.rank != 3 {
            return Err(invalid(format!("rank must be 2 or 3; got {}", self.rank)));
        }
        if self.frame_index < -1 {
            return Err(invalid(format!(
                "frame_index must be >= -1; got {}",
                self.frame_index
            )));
        }
        if let Some((r, c)) = self.frame_dim {
            if r == 0 || c == 0 {
                return Err(invalid(format!(
                    "frame size must be at least 1x1; got {c}x{r}"
                )));
            }
        }
        if let Some(&s) = st.state.iter().find(|&&s| s > PREDICTED) {
            return Err(invalid(format!(
                "track states must be in 0..={PREDICTED}; got {s}"
            )));
        }
        let scalars_finite = all_finite(&self.com)
            && all_finite(self.h.iter().flatten())
            && self.gaze.is_none_or(|g| all_finite(&g));
        if !scalars_finite {
            return Err(invalid("gaze, com and h must be finite".into()));
        }
        let columns_finite = [
            ("x", all_finite(st.x.iter().flat_map(|v| v.iter()))),
            ("p", all_finite(st.p.iter().flat_map(|v| v.iter()))),
            ("pos", all_finite(st.pos.iter().flatten())),
            ("tmpl", all_finite(&st.tmpl)),
            ("hist", all_finite(st.hist.iter().flatten())),
            ("s", all_finite(st.s.iter().flat_map(|v| v.iter()))),
            ("s_cov", all_finite(st.s_cov.iter().flat_map(|v| v.iter()))),
            ("info", all_finite(st.info.iter().flat_map(|v| v.iter()))),
            ("ivec", all_finite(st.ivec.iter().flat_map(|v| v.iter()))),
            ("out", all_finite(st.out.iter().flatten())),
        ];
        for (name, ok) in columns_finite {
            if !ok {
                return Err(invalid(format!("{name} must contain only finite values")));
            }
        }
        for k in 0..n {
            if !st.has_filter[k] {
                continue;
            }
            let p = &st.p[k];
            let scale = p.abs().max().max(1e-300);
            let sym = (p - p.transpose()).abs().max() <= 1e-9 * scale;
            if !sym || Cholesky::new((p + p.transpose()) * 0.5).is_none() {
                return Err(invalid(format!(
                    "covariance p of track {} is not symmetric positive definite",
                    st.id[k]
                )));
            }
        }
        Ok(())
    }
}

impl Tracker {
    /// A copy of everything this tracker carries over to the next frame.
    pub fn snapshot(&self) -> TrackerState {
        TrackerState {
            cfg: self.cfg.clone(),
            store: self.store.clone(),
            next_id: self.next_id,
            mode: self.mode,
            rank: self.rank,
            gaze: self.gaze,
            com: self.com,
            h: self.h,
            h_valid: self.h_valid,
            frame_index: self.frame_index,
            frame_dim: self.frame_dim,
        }
    }

    /// A tracker that continues exactly where the one the state was taken from stopped.
    /// The state is validated first (`InvalidInput` naming the offending field).
    pub fn from_snapshot(state: TrackerState) -> Result<Tracker, TrackError> {
        state.validate()?;
        let mut t = Tracker::new(state.cfg)?;
        t.store = state.store;
        t.next_id = state.next_id;
        t.mode = state.mode;
        t.rank = state.rank;
        t.gaze = state.gaze;
        t.com = state.com;
        t.h = state.h;
        t.h_valid = state.h_valid;
        t.frame_index = state.frame_index;
        t.frame_dim = state.frame_dim;
        Ok(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::patch::GreyView;
    use numpy::ndarray::Array2;

    /// A textured frame shifted by (dx, dy) px and the texture's grid corners.
    fn frame(dx: usize, dy: usize) -> (Array2<u8>, Vec<[f64; 2]>) {
        let (w, h) = (64usize, 48usize);
        let img = Array2::from_shape_fn((h, w), |(y, x)| {
            let (x, y) = (x + 40 - dx, y + 40 - dy);
            (((x / 6 + y / 6) % 2) as u8) * 150 + ((x * 7 + y * 13) % 31) as u8 * 3
        });
        let mut cs = Vec::new();
        for gy in 0..5 {
            for gx in 0..7 {
                cs.push([(6 + 8 * gx + dx) as f64, (6 + 8 * gy + dy) as f64]);
            }
        }
        (img, cs)
    }

    fn run(t: &mut Tracker, k: usize) -> Vec<(i64, [f64; 2], u8)> {
        let (img, cs) = frame(k % 3, k % 2);
        t.step(&GreyView::U8(img.view()), &cs, [0.0, 0.0]).unwrap();
        (0..t.store.len())
            .map(|i| (t.store.id[i], t.store.out[i], t.store.state[i]))
            .collect()
    }

    #[test]
    fn restored_tracker_continues_identically() {
        let mut a = Tracker::new(Config::default()).unwrap();
        for k in 0..6 {
            run(&mut a, k);
        }
        let mut b = Tracker::from_snapshot(a.snapshot()).unwrap();
        for k in 6..15 {
            assert_eq!(run(&mut a, k), run(&mut b, k));
        }
    }

    #[test]
    fn inconsistent_states_are_rejected() {
        let mut a = Tracker::new(Config::default()).unwrap();
        for k in 0..3 {
            run(&mut a, k);
        }
        let good = a.snapshot();
        assert!(good.validate().is_ok() && good.n_tracks() > 0);
        let mut cases: Vec<TrackerState> = Vec::new();
        let mut s = good.clone();
        s.store.tmpl.pop();
        cases.push(s);
        let mut s = good.clone();
        s.store.hits.pop();
        cases.push(s);
        let mut s = good.clone();
        s.store.id.swap(0, 1);
        cases.push(s);
        let mut s = good.clone();
        s.next_id = 0;
        cases.push(s);
        let mut s = good.clone();
        s.mode = 7;
        cases.push(s);
        let mut s = good.clone();
        s.rank = 4;
        cases.push(s);
        let mut s = good.clone();
        s.store.state[0] = 9;
        cases.push(s);
        let mut s = good.clone();
        s.store.out[0][1] = f64::NAN;
        cases.push(s);
        let mut s = good.clone();
        let k = s.store.has_filter.iter().position(|&f| f).unwrap();
        s.store.p[k] = -s.store.p[k];
        cases.push(s);
        let mut s = good.clone();
        s.cfg.patch_size = 4;
        cases.push(s);
        let mut s = good;
        s.frame_dim = Some((0, 5));
        cases.push(s);
        for s in cases {
            assert!(matches!(
                Tracker::from_snapshot(s),
                Err(TrackError::InvalidInput(_))
            ));
        }
    }
}
