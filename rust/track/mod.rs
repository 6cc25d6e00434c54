//! The per-frame tracking step (SPEC steps 2–10), one stage per module over one state.
//!
//! [`Tracker`] holds a [`TrackerState`] (the only data kept between frames; a snapshot is a
//! clone) and a [`Scratch`] (per-frame buffers, each owned by one stage). [`Tracker::step`] is the
//! list of stage calls in SPEC order: Kalman matching (Reid–Murray), then — in AFFINE mode —
//! basis fit, outlier rejection, re-fit, forced matches, structure and the gaze from the
//! basis (Manku et al. 1997). The NumPy twin is `affinetrack.reference.ReferenceCore`; both
//! follow docs/algorithm.md rule for rule. After warm-up nothing is allocated per corner
//! per frame: every buffer is reused.
//!
//! Stages: [`corners`] (patches, grid) · [`predict`] · [`match_`] · [`search`] ·
//! [`coherence`] (opt-in) · [`refine`] (sub-pixel, opt-in) · [`background`] · [`affine`]
//! (fit, outliers, refit) · [`forced`] · [`update`] (filters, new tracks, dropping) ·
//! [`structure`] · [`gaze`] · [`init`]; shared: [`gate`], [`store`], [`state`].

pub mod affine;
pub mod background;
pub mod coherence;
pub mod corners;
pub mod forced;
pub mod gate;
pub mod gaze;
pub mod init;
pub mod match_;
pub mod predict;
pub mod refine;
pub mod scratch;
pub mod search;
pub mod state;
pub mod store;
pub mod structure;
pub mod update;

use crate::config::Config;
use crate::core::patch::GreyView;
use crate::error::TrackError;

pub use scratch::Scratch;
pub use state::{Mode, TrackState, TrackerState, STATE_VERSION};
pub use store::Store;

/// The background's image-motion field about a centre, from `EgoMotion`'s similarity: at
/// image point p it moves by `background` + σ (p − c) + ω (p − c)⊥, (x, y)⊥ = (−y, x).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionField {
    /// σ (scale change per frame).
    pub scale: f64,
    /// ω (radians per frame).
    pub rotation: f64,
    /// c (px).
    pub centre: [f64; 2],
    /// Whether the camera displacement u of the prediction is the field's too (u minus
    /// the offset at each track), as with `ego_motion="auto"`.
    pub on_ego: bool,
}

/// Largest |σ|, |ω| of a motion field accepted.
pub const MAX_FIELD: f64 = 1.0;

impl MotionField {
    /// The field's offset at p: σ (p − c) + ω (p − c)⊥.
    pub fn offset(&self, p: [f64; 2]) -> [f64; 2] {
        let (dx, dy) = (p[0] - self.centre[0], p[1] - self.centre[1]);
        [
            self.scale * dx - self.rotation * dy,
            self.scale * dy + self.rotation * dx,
        ]
    }

    fn check(&self) -> Result<(), TrackError> {
        if bounded(&[self.scale, self.rotation], MAX_FIELD) && bounded(&self.centre, MAX_EGO_MOTION)
        {
            return Ok(());
        }
        Err(TrackError::InvalidInput(format!(
            "motion field must have finite scale and rotation with |.| <= {MAX_FIELD} and a \
             finite centre with |x|, |y| <= {MAX_EGO_MOTION:e} px; got scale {}, rotation {}, \
             centre ({}, {})",
            self.scale, self.rotation, self.centre[0], self.centre[1]
        )))
    }
}

/// Whether every value is finite with |v| ≤ `limit`.
fn bounded(values: &[f64], limit: f64) -> bool {
    values.iter().all(|v| v.is_finite() && v.abs() <= limit)
}

/// Each track's motion-field offset at its last position (`Scratch::delta`), and whether
/// the background (only with a measured `background`) and the prediction use it.
fn field_offsets(st: &TrackerState, sc: &mut Scratch, field: Option<MotionField>, measured: bool) {
    sc.delta.clear();
    sc.field_background = false;
    sc.field_ego = false;
    if let Some(f) = field {
        sc.delta.extend(st.store.pos.iter().map(|&p| f.offset(p)));
        sc.field_background = measured;
        sc.field_ego = f.on_ego;
    }
}

/// Largest ego-motion accepted per axis (px per frame): far beyond any real camera, small
/// enough that predicted positions stay finite over every track's lifetime.
pub const MAX_EGO_MOTION: f64 = 1e6;

/// Per-frame scalars of one step (the per-corner rows are read from the store).
#[derive(Clone, Debug)]
pub struct FrameSummary {
    pub mode: Mode,
    pub gaze: [f64; 2],
    pub com: [f64; 2],
    pub h: [[f64; 4]; 2],
    pub h_valid: bool,
    pub rank: usize,
    pub n_detected: usize,
    pub n_matched: usize,
    pub n_rejected: usize,
    pub n_forced: usize,
    /// Tracks found by the direct search (`search.rs`) before the structure's test.
    pub n_searched: usize,
    /// Matches moved to sub-pixel against their track's template (`refine.rs`).
    pub n_refined: usize,
    pub n_new: usize,
    pub n_predicted: usize,
    pub n_tracks: usize,
    pub rms_error: f64,
    /// Model health: share of the basis set inside the structure gate (NaN without a fit).
    pub basis_inliers: f64,
    /// The basis set's median normalised residual under the first fit (NaN without one).
    pub basis_residual: f64,
    pub structure_variance: f64,
    pub gaze_speed: f64,
}

/// The tracker core: the persistent state and the stages' scratch buffers.
#[derive(Debug)]
pub struct Tracker {
    pub state: TrackerState,
    scratch: Scratch,
}

impl Tracker {
    /// A tracker that has seen no frame; `InvalidConfig` for a bad config.
    pub fn new(cfg: Config) -> Result<Self, TrackError> {
        cfg.validate()?;
        Ok(Tracker {
            state: TrackerState::new(cfg),
            scratch: Scratch::default(),
        })
    }

    /// The configuration.
    pub fn cfg(&self) -> &Config {
        &self.state.cfg
    }

    /// Forget every track; the next frame starts a new stream.
    pub fn reset(&mut self) {
        let cfg = self.state.cfg.clone();
        self.state = TrackerState::new(cfg);
    }

    /// A copy of everything this tracker carries over to the next frame.
    pub fn snapshot(&self) -> TrackerState {
        self.state.clone()
    }

    /// A tracker that continues exactly where the one the state was taken from stopped.
    /// The state is validated first (`InvalidInput` naming the offending field).
    pub fn from_snapshot(state: TrackerState) -> Result<Tracker, TrackError> {
        state.validate()?;
        Ok(Tracker {
            state,
            scratch: Scratch::default(),
        })
    }

    /// One frame: `corners` are (x, y) pairs, `u` the camera displacement since the last
    /// frame (px). Every input check comes before the first change of state: a rejected
    /// frame (`InvalidFrame`) or bad corners/ego-motion (`InvalidInput`) change nothing.
    pub fn step(
        &mut self,
        img: &GreyView,
        corners: &[[f64; 2]],
        u: [f64; 2],
    ) -> Result<FrameSummary, TrackError> {
        self.step_with_background(img, corners, u, None)
    }

    /// [`Tracker::step`] with the background's image motion this frame measured from the
    /// image (`background`, px; finite, |·| ≤ `MAX_EGO_MOTION`): the background model
    /// then uses it instead of its own estimate (the surround's median, or −u).
    pub fn step_with_background(
        &mut self,
        img: &GreyView,
        corners: &[[f64; 2]],
        u: [f64; 2],
        background: Option<[f64; 2]>,
    ) -> Result<FrameSummary, TrackError> {
        self.step_with_field(img, corners, u, background, None, None)
    }

    /// [`Tracker::step_with_background`] with the background's motion field measured this
    /// frame (`field`, from `EgoMotion`'s similarity): each track's background
    /// displacement is `background` plus the field's offset at the track's last position,
    /// and with `field.on_ego` its camera displacement is `u` minus that offset. Ignored
    /// for the background without `background`.
    ///
    /// `region` (x0, y0, x1, y1; px, x1 and y1 exclusive): where the detector looked for
    /// `corners` (None: the whole frame). With `search_new_tracks` only a new track whose
    /// last position lies in it is searched for: one outside it was not missed by the
    /// detector, which did not look there.
    pub fn step_with_field(
        &mut self,
        img: &GreyView,
        corners: &[[f64; 2]],
        u: [f64; 2],
        background: Option<[f64; 2]>,
        field: Option<MotionField>,
        region: Option<[f64; 4]>,
    ) -> Result<FrameSummary, TrackError> {
        self.check_frame(img)?;
        self.check_points(img.dim(), corners, u)?;
        if let Some(r) = region {
            if !(r.iter().all(|v| v.is_finite()) && r[0] <= r[2] && r[1] <= r[3]) {
                return Err(TrackError::InvalidInput(format!(
                    "region must be finite (x0, y0, x1, y1) with x0 <= x1 and y0 <= y1; \
                     got ({}, {}, {}, {})",
                    r[0], r[1], r[2], r[3]
                )));
            }
        }
        if let Some(b) = background {
            if !bounded(&b, MAX_EGO_MOTION) {
                return Err(TrackError::InvalidInput(format!(
                    "background motion must be finite with |dx|, |dy| <= {MAX_EGO_MOTION:e} px; \
                     got ({}, {})",
                    b[0], b[1]
                )));
            }
        }
        if let Some(f) = &field {
            f.check()?;
        }
        let (st, sc) = (&mut self.state, &mut self.scratch);
        sc.region = region;
        st.frame_dim = Some(img.dim());
        st.frame_index += 1;
        let gaze0 = gaze::previous(st, img.dim(), corners);
        st.h_valid = false;
        corners::prepare(&mut sc.det, img, corners, &st.cfg);
        field_offsets(st, sc, field, background.is_some());
        predict::run(st, sc, u); // 2. predict
        match_::run(st, sc, corners); // 2. gate, correlate, assign one-to-one
                                      // tracks the detector missed, searched for directly; from here on `corners` is the
                                      // frame's corners followed by the searched ones
        let mut ext = std::mem::take(&mut sc.ext);
        ext.clear();
        ext.extend_from_slice(corners);
        let n_detected = corners.len();
        let mut n_searched = search::run(st, sc, img, &mut ext);
        // a match of a track without structure that moves unlike its neighbours (opt-in); a
        // dropped searched match no longer counts
        n_searched -= coherence::run(st, sc, &ext);
        // the corner budget: the tracks beyond max_tracks end (update::evict)
        n_searched -= update::evict(st, sc, n_detected);
        // every match to sub-pixel against the track's template: reported at the end only;
        // a match outside the object set that the template refuses is dropped (refine_drop)
        let (n_refined, dropped_searched) = refine::run(st, sc, img, &ext);
        n_searched -= dropped_searched;
        let corners = &ext[..];
        gaze::centre_of_mass(st, &sc.assign.track, corners); // 3. centre of mass
        affine::select(st, &mut sc.affine, &sc.assign.track, &sc.weak); // candidates, basis set
        sc.background = background::displacement(
            st,
            &sc.assign.track,
            corners,
            u,
            background,
            &mut sc.surround,
            &sc.affine.basis,
        );
        background::accumulate(st, sc);
        let follow = gaze::follow(st, &sc.assign.track, corners, gaze0); // KALMAN-mode gaze
        let affine = affine::run(st, sc, corners, n_detected); // 5–6. basis, outliers, re-fit
        let fit = affine.fit.as_ref();
        // 8. forced matches, while the corner budget has room
        let n_forced = forced::run(st, sc, fit, corners);
        let n_forced = n_forced - update::cap_forced(st, sc, n_forced);
        update::observe(st, sc, corners, u)?; // 10. update the observed filters
        let n_new = update::spawn(st, sc, corners); // new tracks
        let n_deferred = update::keep_deferred(st, sc, corners, u)?; // if room, else predicted
        structure::run(st, fit, &sc.weak); // 7. structure of every corner seen
        let mut gaze = gaze::fixate(st, fit, follow); // 9. gaze
        let mode = if st.cfg.apply_structure {
            st.mode
        } else {
            Mode::Kalman
        };
        if st.mode == Mode::Kalman {
            init::run(st, &mut sc.init); // 3–4. initialise
        } else {
            // a planar model that misfits, re-seeded: the frame's gaze is the new model's
            if init::recheck_rank(st, &mut sc.init, affine.basis_residual) {
                gaze = gaze::fixate(st, fit, follow);
            }
        }
        refine::report(st, sc); // the refined positions: reported, used by nothing above
        refine::capture(st, img, &mut sc.refine_buf); // the refinement templates of the tracks seen
        update::drop_stale(st, &mut sc.keep, &sc.evicted);
        background::classify(st); // membership of every track
        sc.ext = ext;
        let mut summary = self.summary(mode, gaze, n_detected);
        summary.n_searched = n_searched;
        summary.n_refined = n_refined;
        summary.n_rejected = affine.n_rejected - n_deferred;
        summary.n_forced = n_forced;
        summary.n_new = n_new;
        summary.rms_error = affine.rms_error;
        summary.basis_inliers = affine.basis_inliers;
        summary.basis_residual = affine.basis_residual;
        summary.gaze_speed = (gaze[0] - gaze0[0]).hypot(gaze[1] - gaze0[1]);
        Ok(summary)
    }

    /// The frame's summary from the state after the step (the stage counts are zero).
    fn summary(&self, mode: Mode, gaze: [f64; 2], n_detected: usize) -> FrameSummary {
        let st = &self.state;
        let s = &st.store;
        let (mut n_matched, mut n_predicted) = (0, 0);
        let (mut var_sum, mut var_n) = (0.0, 0usize);
        for i in 0..s.len() {
            match s.state[i] {
                TrackState::Matched => n_matched += 1,
                TrackState::Predicted => n_predicted += 1,
                _ => {}
            }
            if s.s_known[i] {
                var_sum += s.s_cov[i].trace() / st.rank as f64;
                var_n += 1;
            }
        }
        FrameSummary {
            mode,
            gaze,
            com: st.com,
            h: st.h,
            h_valid: st.h_valid,
            rank: st.rank,
            n_detected,
            n_matched,
            n_rejected: 0,
            n_forced: 0,
            n_searched: 0,
            n_refined: 0,
            n_new: 0,
            n_predicted,
            n_tracks: s.len(),
            rms_error: f64::NAN,
            basis_inliers: f64::NAN,
            basis_residual: f64::NAN,
            structure_variance: if var_n > 0 {
                var_sum / var_n as f64
            } else {
                f64::NAN
            },
            gaze_speed: 0.0,
        }
    }

    /// Smallest frame side (px) the core accepts: the correlation patch plus a pixel of
    /// border on each side (`patch_size + 2`).
    pub fn min_frame_side(&self) -> usize {
        self.state.cfg.patch_size + 2
    }

    /// Check a frame against the stream, changing nothing: at least `min_frame_side` px
    /// in each direction, the same (rows, cols) as the stream's first frame (until
    /// `reset`), and for float frames every pixel finite. `InvalidFrame` saying what was
    /// expected and what came.
    pub fn check_frame(&self, img: &GreyView) -> Result<(), TrackError> {
        let (rows, cols) = img.dim();
        let side = self.min_frame_side();
        if rows < side || cols < side {
            return Err(TrackError::InvalidFrame(format!(
                "frame {cols}x{rows} (W x H) is too small: at least {side}x{side} px needed \
                 for patch_size={}",
                self.state.cfg.patch_size
            )));
        }
        if let Some((r0, c0)) = self.state.frame_dim {
            if (r0, c0) != (rows, cols) {
                return Err(TrackError::InvalidFrame(format!(
                    "frame size changed from {c0}x{r0} to {cols}x{rows} (W x H); call reset() \
                     to start a new stream"
                )));
            }
        }
        if let GreyView::F32(a) = img {
            if let Some(v) = a.iter().find(|v| !v.is_finite()) {
                return Err(TrackError::InvalidFrame(format!(
                    "frame contains non-finite values (e.g. {v})"
                )));
            }
        }
        Ok(())
    }

    /// Check one frame's corners and ego-motion, changing nothing: corners finite and
    /// inside the `dim` = (rows, cols) frame (x in [−0.5, cols − 0.5], y likewise), the
    /// ego-motion finite with |u| ≤ `MAX_EGO_MOTION` per axis.
    pub fn check_points(
        &self,
        dim: (usize, usize),
        corners: &[[f64; 2]],
        u: [f64; 2],
    ) -> Result<(), TrackError> {
        if !bounded(&u, MAX_EGO_MOTION) {
            return Err(TrackError::InvalidInput(format!(
                "ego_motion must be finite with |dx|, |dy| <= {MAX_EGO_MOTION:e} px; got ({}, {})",
                u[0], u[1]
            )));
        }
        let (rows, cols) = (dim.0 as f64, dim.1 as f64);
        let inside =
            |c: &[f64; 2]| c[0] >= -0.5 && c[0] <= cols - 0.5 && c[1] >= -0.5 && c[1] <= rows - 0.5;
        if let Some(k) = corners
            .iter()
            .position(|c| !(c[0].is_finite() && c[1].is_finite()))
        {
            return Err(TrackError::InvalidInput(format!(
                "corners contain NaN or infinite values (row {k})"
            )));
        }
        let outside = corners.iter().filter(|c| !inside(c)).count();
        if outside > 0 {
            return Err(TrackError::InvalidInput(format!(
                "{outside} corner(s) lie outside the {}x{} frame",
                dim.1, dim.0
            )));
        }
        Ok(())
    }
}
