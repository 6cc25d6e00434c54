//! The tracker's persistent state: everything that carries over from one frame to the next,
//! as plain data, to save a run and resume it exactly.
//!
//! [`TrackerState`] holds the configuration, the track store and the per-stream scalars
//! (mode, rank, gaze, basis, counters, frame size). It is the only data a
//! [`Tracker`](crate::track::Tracker) keeps between frames: the per-frame scratch buffers
//! are cleared by every stage before use, so a snapshot is a clone and a tracker restored
//! from one gives bit-identical results. [`TrackerState::validate`] checks a state that
//! came from outside (a file, Python) so that a restored tracker can never index out of
//! bounds or start from values the algorithm cannot produce.

use std::fmt;

use nalgebra::Cholesky;

use crate::config::Config;
use crate::error::TrackError;
use crate::track::store::{Dims, Store};

/// Version of the state layout; bumped when a field is added or changes meaning.
pub const STATE_VERSION: i64 = 1;

/// A value that is not the code of any variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BadCode {
    pub what: &'static str,
    pub code: u8,
    pub max: u8,
}

impl fmt::Display for BadCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} must be in 0..={}; got {}",
            self.what, self.max, self.code
        )
    }
}

/// A track's state in this frame (FrameResult.state, tracks.csv); names in
/// `affinetrack.codes.STATE_NAMES`.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TrackState {
    /// Started this frame from a corner no track took.
    New = 0,
    /// Kalman-matched.
    Matched = 1,
    /// Matched near its structure prediction (SPEC step 8).
    Forced = 2,
    /// Its Kalman match was an outlier of the affine structure.
    Rejected = 3,
    /// Not observed: the filter's prediction.
    Predicted = 4,
}

impl TrackState {
    /// Observed this frame at its output position.
    pub fn observed(self) -> bool {
        matches!(
            self,
            TrackState::New | TrackState::Matched | TrackState::Forced
        )
    }
}

impl TryFrom<u8> for TrackState {
    type Error = BadCode;
    fn try_from(code: u8) -> Result<Self, BadCode> {
        Ok(match code {
            0 => TrackState::New,
            1 => TrackState::Matched,
            2 => TrackState::Forced,
            3 => TrackState::Rejected,
            4 => TrackState::Predicted,
            _ => {
                return Err(BadCode {
                    what: "track states",
                    code,
                    max: 4,
                })
            }
        })
    }
}

/// A track's membership (FrameResult.member, tracks.csv); names in
/// `affinetrack.codes.MEMBER_NAMES`.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Member {
    /// Neither admitted nor moving with the background (yet).
    Unknown = 0,
    /// Admitted to the object set.
    Object = 1,
    /// Moved with the background over its recent frames.
    Background = 2,
}

impl TryFrom<u8> for Member {
    type Error = BadCode;
    fn try_from(code: u8) -> Result<Self, BadCode> {
        match code {
            0 => Ok(Member::Unknown),
            1 => Ok(Member::Object),
            2 => Ok(Member::Background),
            _ => Err(BadCode {
                what: "members",
                code,
                max: 2,
            }),
        }
    }
}

/// The tracker's mode (SPEC step 3); names in `affinetrack.codes.MODE_NAMES`.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Mode {
    /// Kalman matching only; gaze = centre of mass.
    Kalman = 0,
    /// Kalman matching plus affine structure.
    Affine = 1,
}

impl TryFrom<u8> for Mode {
    type Error = BadCode;
    fn try_from(code: u8) -> Result<Self, BadCode> {
        match code {
            0 => Ok(Mode::Kalman),
            1 => Ok(Mode::Affine),
            _ => Err(BadCode {
                what: "mode",
                code,
                max: 1,
            }),
        }
    }
}

/// Everything a tracker carries from frame to frame.
#[derive(Clone, Debug)]
pub struct TrackerState {
    pub cfg: Config,
    pub store: Store,
    pub next_id: i64,
    pub mode: Mode,
    pub rank: usize,
    pub gaze: Option<[f64; 2]>,
    pub com: [f64; 2],
    pub h: [[f64; 4]; 2],
    pub h_valid: bool,
    pub frame_index: i64,
    /// (rows, cols) of the stream's frames, fixed by the first frame; None after reset.
    pub frame_dim: Option<(usize, usize)>,
}

fn invalid(msg: String) -> TrackError {
    TrackError::InvalidInput(format!("tracker state: {msg}"))
}

fn all_finite<'a>(it: impl IntoIterator<Item = &'a f64>) -> bool {
    it.into_iter().all(|v| v.is_finite())
}

impl TrackerState {
    /// The state of a tracker that has seen no frame.
    pub fn new(cfg: Config) -> TrackerState {
        TrackerState {
            cfg,
            store: Store::default(),
            next_id: 0,
            mode: Mode::Kalman,
            rank: 3,
            gaze: None,
            com: [0.0; 2],
            h: [[0.0; 4]; 2],
            h_valid: false,
            frame_index: -1,
            frame_dim: None,
        }
    }

    /// Number of tracks in the store.
    pub fn n_tracks(&self) -> usize {
        self.store.len()
    }

    /// The store's config-derived widths (patch_size², history_frames).
    pub fn dims(&self) -> Dims {
        Dims {
            patch: self.cfg.patch_size * self.cfg.patch_size,
            history: self.cfg.history_frames,
            refine: match self.cfg.template_window() {
                0 => 0,
                w => (w + 2) * (w + 2),
            },
        }
    }

    /// Check the state is one a tracker can continue from: a valid config; every store
    /// column with its width per track (`tmpl` patch_size² and `hist` history_frames);
    /// ids strictly increasing, ≥ 0 and below `next_id`; rank in range; every number
    /// finite; the covariance of each filtered track symmetric positive definite; a frame
    /// size of at least 1 × 1. (Modes and track states are enums: in range by type.)
    pub fn validate(&self) -> Result<(), TrackError> {
        self.cfg
            .validate()
            .map_err(|e| invalid(format!("config: {e}")))?;
        self.store.check_lengths(self.dims())?;
        self.validate_ids()?;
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
        let scalars_finite = all_finite(&self.com)
            && all_finite(self.h.iter().flatten())
            && self.gaze.is_none_or(|g| all_finite(&g));
        if !scalars_finite {
            return Err(invalid("gaze, com and h must be finite".into()));
        }
        self.store.check_finite()?;
        self.validate_covariances()
    }

    fn validate_ids(&self) -> Result<(), TrackError> {
        if self.next_id < 0 {
            return Err(invalid(format!(
                "next_id must be >= 0; got {}",
                self.next_id
            )));
        }
        let id = &self.store.id;
        for k in 0..id.len() {
            if id[k] < 0 || id[k] >= self.next_id {
                return Err(invalid(format!(
                    "track id {} must lie in [0, next_id = {})",
                    id[k], self.next_id
                )));
            }
            if k > 0 && id[k] <= id[k - 1] {
                return Err(invalid(format!(
                    "track ids must be strictly increasing; {} is followed by {}",
                    id[k - 1],
                    id[k]
                )));
            }
        }
        Ok(())
    }

    fn validate_covariances(&self) -> Result<(), TrackError> {
        let st = &self.store;
        for k in 0..st.len() {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::patch::GreyView;
    use crate::track::Tracker;
    use ndarray::Array2;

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

    fn run(t: &mut Tracker, k: usize) -> Vec<(i64, [f64; 2], TrackState)> {
        let (img, cs) = frame(k % 3, k % 2);
        t.step(&GreyView::U8(img.view()), &cs, [0.0, 0.0]).unwrap();
        let st = &t.state.store;
        (0..st.len())
            .map(|i| (st.id[i], st.out[i], st.state[i]))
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
        s.rank = 4;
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
        assert!(TrackState::try_from(9).is_err() && Mode::try_from(7).is_err());
        for s in cases {
            assert!(matches!(
                Tracker::from_snapshot(s),
                Err(TrackError::InvalidInput(_))
            ));
        }
    }
}
