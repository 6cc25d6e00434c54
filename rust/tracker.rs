//! The per-frame tracking step (SPEC steps 2–10) over a struct-of-arrays track store.
//!
//! Kalman matching (Reid–Murray), then — in AFFINE mode — basis fit, outlier rejection,
//! re-fit, forced matches and the gaze from the basis (Manku et al. 1997). The NumPy twin is
//! `affinetrack.reference.ReferenceCore`; both follow docs/algorithm.md rule for rule.
//! After warm-up nothing is allocated per corner per frame: every buffer is reused.

use nalgebra::{Matrix2, Matrix3, Matrix4, Vector2, Vector3, Vector4};

use crate::error::TrackError;
use crate::factor;
use crate::grid::Grid;
use crate::kalman;
use crate::lstsq::{self, BasisFit, BasisSolver};
use crate::patch::{self, GreyView};

/// Per-corner states (FrameResult.state, tracks.csv).
pub const NEW: u8 = 0;
pub const MATCHED: u8 = 1;
pub const FORCED: u8 = 2;
pub const REJECTED: u8 = 3;
pub const PREDICTED: u8 = 4;
/// Track modes.
pub const KALMAN: u8 = 0;
pub const AFFINE: u8 = 1;

/// The parameters the core reads (see `affinetrack.config.TrackerConfig` for meanings).
#[derive(Clone, Debug)]
pub struct Config {
    pub patch_size: usize,
    pub min_correlation: f64,
    pub measurement_sigma: f64,
    pub process_noise: f64,
    pub gate_chi2: f64,
    pub init_search_radius: f64,
    pub max_search_radius: f64,
    pub max_missed: u32,
    pub max_missed_structured: u32,
    pub history_frames: usize,
    pub min_affine_corners: usize,
    pub basis_corners: usize,
    pub min_basis_corners: usize,
    pub degenerate_ratio: f64,
    pub max_affine_residual: f64,
    pub structure_gate_chi2: f64,
    pub max_force_radius: f64,
    pub apply_structure: bool,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            patch_size: 9,
            min_correlation: 0.8,
            measurement_sigma: 1.5,
            process_noise: 1.0,
            gate_chi2: 9.21,
            init_search_radius: 10.0,
            max_search_radius: 25.0,
            max_missed: 5,
            max_missed_structured: 25,
            history_frames: 6,
            min_affine_corners: 8,
            basis_corners: 50,
            min_basis_corners: 6,
            degenerate_ratio: 2.0,
            max_affine_residual: 1.5,
            structure_gate_chi2: 9.21,
            max_force_radius: 20.0,
            apply_structure: true,
        }
    }
}

impl Config {
    /// Reject values the algorithm cannot run with (the Python front checks ranges too).
    pub fn validate(&self) -> Result<(), TrackError> {
        let bad = |name: &str, why: &str| Err(TrackError::InvalidInput(format!("{name} {why}")));
        if self.patch_size < 3 || self.patch_size % 2 == 0 || self.patch_size > 31 {
            return bad("patch_size", "must be odd and in [3, 31]");
        }
        let positive = [
            ("min_correlation", self.min_correlation),
            ("measurement_sigma", self.measurement_sigma),
            ("process_noise", self.process_noise),
            ("gate_chi2", self.gate_chi2),
            ("init_search_radius", self.init_search_radius),
            ("max_search_radius", self.max_search_radius),
            ("max_affine_residual", self.max_affine_residual),
            ("structure_gate_chi2", self.structure_gate_chi2),
            ("max_force_radius", self.max_force_radius),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, "must be a finite number > 0");
            }
        }
        if self.min_correlation >= 1.0 {
            // the NCC of identical patches is 1 only up to rounding: 1 would match at random
            return bad("min_correlation", "must be < 1 (e.g. 0.999)");
        }
        if !(self.degenerate_ratio.is_finite() && self.degenerate_ratio >= 1.0) {
            return bad("degenerate_ratio", "must be a finite number >= 1");
        }
        if self.history_frames < 2 || self.history_frames > 100 {
            return bad("history_frames", "must be in [2, 100]");
        }
        if self.min_affine_corners < 4 || self.min_basis_corners < 4 {
            return bad("min_affine_corners/min_basis_corners", "must be >= 4");
        }
        if self.basis_corners < self.min_affine_corners {
            return bad("basis_corners", "must be >= min_affine_corners");
        }
        Ok(())
    }
}

/// Per-frame scalars of one step (the per-corner rows are read from the store).
#[derive(Clone, Debug, Default)]
pub struct FrameSummary {
    pub mode: u8,
    pub gaze: [f64; 2],
    pub com: [f64; 2],
    pub h: [[f64; 4]; 2],
    pub h_valid: bool,
    pub rank: usize,
    pub n_detected: usize,
    pub n_matched: usize,
    pub n_rejected: usize,
    pub n_forced: usize,
    pub n_new: usize,
    pub n_predicted: usize,
    pub n_tracks: usize,
    pub rms_error: f64,
    pub structure_variance: f64,
    pub gaze_speed: f64,
}

/// Struct-of-arrays store of every live track; index order = creation order (ids ascending).
#[derive(Clone, Debug, Default)]
pub struct Store {
    pub id: Vec<i64>,
    pub x: Vec<Vector4<f64>>,
    pub p: Vec<Matrix4<f64>>,
    pub has_filter: Vec<bool>,
    pub pos: Vec<[f64; 2]>,
    /// side² normalised template per track, contiguous.
    pub tmpl: Vec<f64>,
    pub hits: Vec<u32>,
    pub seen: Vec<u32>,
    pub missed: Vec<u32>,
    /// history_frames positions per track, oldest first, contiguous.
    pub hist: Vec<[f64; 2]>,
    pub s_known: Vec<bool>,
    pub s: Vec<Vector3<f64>>,
    pub s_cov: Vec<Matrix3<f64>>,
    pub info: Vec<Matrix3<f64>>,
    pub ivec: Vec<Vector3<f64>>,
    pub s_count: Vec<u32>,
    pub state: Vec<u8>,
    pub out: Vec<[f64; 2]>,
}

impl Store {
    pub fn len(&self) -> usize {
        self.id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    fn clear(&mut self) {
        self.truncate(0);
    }

    fn truncate(&mut self, n: usize) {
        self.id.truncate(n);
        self.x.truncate(n);
        self.p.truncate(n);
        self.has_filter.truncate(n);
        self.pos.truncate(n);
        self.hits.truncate(n);
        self.seen.truncate(n);
        self.missed.truncate(n);
        self.s_known.truncate(n);
        self.s.truncate(n);
        self.s_cov.truncate(n);
        self.info.truncate(n);
        self.ivec.truncate(n);
        self.s_count.truncate(n);
        self.state.truncate(n);
        self.out.truncate(n);
    }

    fn clear_structure(&mut self) {
        for i in 0..self.len() {
            self.s_known[i] = false;
            self.s[i] = Vector3::zeros();
            self.s_cov[i] = Matrix3::zeros();
            self.info[i] = Matrix3::zeros();
            self.ivec[i] = Vector3::zeros();
            self.s_count[i] = 0;
        }
    }
}

/// A scored (track, corner) candidate pair.
#[derive(Clone, Copy, Debug)]
struct Pair {
    score: f64,
    track: u32,
    det: u32,
}

/// The tracker core: configuration, track store, mode, and reusable scratch buffers.
#[derive(Debug)]
pub struct Tracker {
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
    /// (rows, cols) of the stream's frames, fixed by the first frame; None after reset.
    pub frame_dim: Option<(usize, usize)>,
    q: Matrix4<f64>,
    side2: usize,
    // scratch (reused every frame)
    dpatch: Vec<f64>,
    dvalid: Vec<bool>,
    dx: Vec<f64>,
    dy: Vec<f64>,
    grid: Grid,
    pairs: Vec<Pair>,
    assign: Vec<i64>,
    det_owner: Vec<i64>,
    forced: Vec<i64>,
    rejected: Vec<i64>,
    preds: Vec<[f64; 2]>,
    idx_a: Vec<usize>,
    idx_b: Vec<usize>,
    fit_s: Vec<[f64; 3]>,
    fit_xy: Vec<[f64; 2]>,
    flags: Vec<bool>,
    keep: Vec<bool>,
    w: Vec<f64>,
    w_in: Vec<f64>,
    solver: BasisSolver,
}

impl Tracker {
    pub fn new(cfg: Config) -> Result<Self, TrackError> {
        cfg.validate()?;
        let side = cfg.patch_size;
        let q = kalman::process_noise(cfg.process_noise);
        Ok(Tracker {
            q,
            side2: side * side,
            cfg,
            store: Store::default(),
            next_id: 0,
            mode: KALMAN,
            rank: 3,
            gaze: None,
            com: [0.0; 2],
            h: [[0.0; 4]; 2],
            h_valid: false,
            frame_index: -1,
            frame_dim: None,
            dpatch: Vec::new(),
            dvalid: Vec::new(),
            dx: Vec::new(),
            dy: Vec::new(),
            grid: Grid::new(),
            pairs: Vec::new(),
            assign: Vec::new(),
            det_owner: Vec::new(),
            forced: Vec::new(),
            rejected: Vec::new(),
            preds: Vec::new(),
            idx_a: Vec::new(),
            idx_b: Vec::new(),
            fit_s: Vec::new(),
            fit_xy: Vec::new(),
            flags: Vec::new(),
            keep: Vec::new(),
            w: Vec::new(),
            w_in: Vec::new(),
            solver: BasisSolver::new(),
        })
    }

    /// Forget every track; the next frame starts a new stream.
    pub fn reset(&mut self) {
        self.store.clear();
        self.store.tmpl.clear();
        self.store.hist.clear();
        self.next_id = 0;
        self.mode = KALMAN;
        self.rank = 3;
        self.gaze = None;
        self.com = [0.0; 2];
        self.h = [[0.0; 4]; 2];
        self.h_valid = false;
        self.frame_index = -1;
        self.frame_dim = None;
    }

    fn r(&self) -> f64 {
        self.cfg.measurement_sigma * self.cfg.measurement_sigma
    }

    /// One frame: `corners` are (x, y) pairs, `u` the camera displacement since the last
    /// frame (px). Corners must be finite (validated by the caller/binding).
    pub fn step(
        &mut self,
        img: &GreyView,
        corners: &[[f64; 2]],
        u: [f64; 2],
    ) -> Result<FrameSummary, TrackError> {
        // every input check comes before the first change of state
        self.check_frame(img)?;
        self.check_points(img.dim(), corners, u)?;
        if !(u[0].is_finite() && u[1].is_finite()) {
            return Err(TrackError::InvalidInput("ego_motion must be finite".into()));
        }
        if corners
            .iter()
            .any(|c| !(c[0].is_finite() && c[1].is_finite()))
        {
            return Err(TrackError::InvalidInput(
                "corners contain NaN or infinite values".into(),
            ));
        }
        let (h_img, w_img) = img.dim();
        if h_img == 0 || w_img == 0 {
            return Err(TrackError::InvalidInput("frame is empty".into()));
        }
        let cfg = self.cfg.clone();
        let r = self.r();
        let half = cfg.patch_size / 2;
        let side2 = self.side2;
        let m = corners.len();
        self.frame_dim = Some((h_img, w_img));
        self.frame_index += 1;

        let gaze0 = match self.gaze {
            Some(g) => g,
            None => {
                let g = if m > 0 {
                    mean_xy(corners.iter().copied())
                } else {
                    [(w_img as f64 - 1.0) / 2.0, (h_img as f64 - 1.0) / 2.0]
                };
                self.com = g;
                g
            }
        };
        self.h_valid = false;

        // corner patches, computed once per frame
        // grow only: extract_normalised writes every element (zeros for a flat patch)
        if self.dpatch.len() < m * side2 {
            self.dpatch.resize(m * side2, 0.0);
        }
        self.dvalid.clear();
        self.dx.clear();
        self.dy.clear();
        for (j, c) in corners.iter().enumerate() {
            let out = &mut self.dpatch[j * side2..(j + 1) * side2];
            let ok = patch::extract_normalised(img, c[0], c[1], half, out);
            self.dvalid.push(ok);
            self.dx.push(c[0]);
            self.dy.push(c[1]);
        }
        self.grid
            .rebuild(&self.dx, &self.dy, cfg.max_search_radius.max(8.0));

        // 1. predict: x' = F x − u, P' = F P Fᵀ + Q (a track without filter: pos − u)
        let n = self.store.len();
        self.preds.clear();
        for i in 0..n {
            let pred = if self.store.has_filter[i] {
                kalman::predict(&mut self.store.x[i], &mut self.store.p[i], &self.q, u);
                [self.store.x[i][0], self.store.x[i][1]]
            } else {
                [self.store.pos[i][0] - u[0], self.store.pos[i][1] - u[1]]
            };
            self.preds.push(pred);
            self.store.state[i] = PREDICTED;
            self.store.out[i] = pred;
        }

        // 2. gate by S = H P Hᵀ + R, correlate; 3. one-to-one assignment by score
        self.pairs.clear();
        if m > 0 {
            for i in 0..n {
                let pr = self.preds[i];
                let filtered = self.store.has_filter[i];
                let rad = if filtered {
                    cfg.max_search_radius
                } else {
                    cfg.init_search_radius
                };
                let s_inv = if filtered {
                    kalman::innovation_cov(&self.store.p[i], r).try_inverse()
                } else {
                    None
                };
                if filtered && s_inv.is_none() {
                    continue;
                }
                let tmpl = &self.store.tmpl[i * side2..(i + 1) * side2];
                let (dpatch, dvalid, pairs) = (&self.dpatch, &self.dvalid, &mut self.pairs);
                self.grid.for_each_in_box(
                    pr[0] - rad,
                    pr[1] - rad,
                    pr[0] + rad,
                    pr[1] + rad,
                    |j| {
                        let d = Vector2::new(corners[j][0] - pr[0], corners[j][1] - pr[1]);
                        if d.dot(&d) > rad * rad || !dvalid[j] {
                            return;
                        }
                        if let Some(si) = s_inv {
                            if d.dot(&(si * d)) > cfg.gate_chi2 {
                                return;
                            }
                        }
                        let sc = patch::ncc(tmpl, &dpatch[j * side2..(j + 1) * side2]);
                        if sc >= cfg.min_correlation {
                            pairs.push(Pair {
                                score: sc,
                                track: i as u32,
                                det: j as u32,
                            });
                        }
                    },
                );
            }
        }
        greedy_assign(&mut self.pairs, n, m, &mut self.assign, &mut self.det_owner);

        // centre of mass of the Kalman-matched corners
        let mut n_km = 0usize;
        let mut sum = [0.0f64; 2];
        for i in 0..n {
            if self.assign[i] >= 0 {
                let z = corners[self.assign[i] as usize];
                sum[0] += z[0];
                sum[1] += z[1];
                n_km += 1;
            }
        }
        if n_km > 0 {
            self.com = [sum[0] / n_km as f64, sum[1] / n_km as f64];
        }

        // 5–8. affine structure
        let mut n_rejected = 0usize;
        let mut n_forced = 0usize;
        let mut rms_error = f64::NAN;
        let mut structure_ok = false;
        let mut h_frame = [[0.0; 4]; 2];
        self.forced.clear();
        self.forced.resize(n, -1);
        self.rejected.clear();
        self.rejected.resize(n, -1);
        if self.mode == AFFINE {
            // candidates: Kalman-matched tracks with known structure, track order
            self.idx_a.clear();
            for i in 0..n {
                if self.assign[i] >= 0 && self.store.s_known[i] {
                    self.idx_a.push(i);
                }
            }
            // basis set: the K with the longest structure history (ties: lower id)
            self.idx_b.clear();
            self.idx_b.extend_from_slice(&self.idx_a);
            {
                let st = &self.store;
                self.idx_b.sort_by(|&a, &b| {
                    st.s_count[b]
                        .cmp(&st.s_count[a])
                        .then(st.id[a].cmp(&st.id[b]))
                });
            }
            self.idx_b.truncate(cfg.basis_corners);
            let fit2 = match self.fit(corners, false) {
                None => None,
                Some(fit1) => {
                    // drop the basis set's outliers under fit1, re-fit
                    self.mark_outliers(&fit1, corners, true);
                    self.fit(corners, true)
                }
            };
            match fit2 {
                None => {
                    self.mode = KALMAN;
                    self.store.clear_structure();
                }
                Some(fit2) => {
                    structure_ok = true;
                    h_frame = fit2.h;
                    // final test of every candidate under fit2
                    self.mark_outliers(&fit2, corners, false);
                    let mut acc = 0.0;
                    let mut cnt = 0usize;
                    for (k, &i) in self.idx_a.iter().enumerate() {
                        if self.flags[k] {
                            continue;
                        }
                        let z = corners[self.assign[i] as usize];
                        let p = lstsq::predict(&h_frame, vec3(&self.store.s[i]));
                        acc += (z[0] - p[0]).powi(2) + (z[1] - p[1]).powi(2);
                        cnt += 1;
                    }
                    if cnt > 0 {
                        rms_error = (acc / cnt as f64).sqrt();
                    }
                    if cfg.apply_structure {
                        for (k, &i) in self.idx_a.iter().enumerate() {
                            if self.flags[k] {
                                let j = self.assign[i];
                                self.rejected[i] = j;
                                self.det_owner[j as usize] = -1;
                                self.assign[i] = -1;
                                n_rejected += 1;
                            }
                        }
                        n_forced = self.force(&fit2, corners);
                    }
                }
            }
        }

        // 6/10. update observed tracks (a rejected track may still be forced elsewhere)
        for i in 0..n {
            if self.rejected[i] >= 0 {
                self.store.state[i] = REJECTED;
                self.store.out[i] = corners[self.rejected[i] as usize];
            }
        }
        for i in 0..n {
            let (j, st) = if self.assign[i] >= 0 {
                (self.assign[i], MATCHED)
            } else if self.forced[i] >= 0 {
                (self.forced[i], FORCED)
            } else {
                continue;
            };
            self.observe(i, j as usize, corners[j as usize], u)?;
            self.store.state[i] = st;
        }
        for i in 0..n {
            let s = self.store.state[i];
            if s == PREDICTED || s == REJECTED {
                self.store.missed[i] += 1;
                self.store.hits[i] = 0;
            }
        }

        // new tracks from every corner no track took
        let mut n_new = 0usize;
        for (j, &z) in corners.iter().enumerate() {
            if self.det_owner[j] >= 0 {
                continue;
            }
            self.push_track(z, j);
            n_new += 1;
        }

        // 7. structure of every corner seen this frame
        if structure_ok {
            for i in 0..self.store.len() {
                let s = self.store.state[i];
                if s == MATCHED || s == FORCED || s == NEW {
                    let z = self.store.out[i];
                    self.accumulate(i, z, &h_frame);
                }
            }
            self.h = h_frame;
            self.h_valid = true;
        }

        // 9. gaze: the basis' translation (affine origin), else the centre of mass
        let gaze = if self.mode == AFFINE && structure_ok && cfg.apply_structure {
            [h_frame[0][3], h_frame[1][3]]
        } else {
            self.com
        };
        self.gaze = Some(gaze);

        let mode_out = if cfg.apply_structure {
            self.mode
        } else {
            KALMAN
        };
        if self.mode == KALMAN {
            self.try_initialise();
        }

        self.drop_stale();

        let nt = self.store.len();
        let mut n_matched = 0;
        let mut n_predicted = 0;
        let mut var_sum = 0.0;
        let mut var_n = 0usize;
        for i in 0..nt {
            match self.store.state[i] {
                MATCHED => n_matched += 1,
                PREDICTED => n_predicted += 1,
                _ => {}
            }
            if self.store.s_known[i] {
                var_sum += self.store.s_cov[i].trace() / self.rank as f64;
                var_n += 1;
            }
        }
        Ok(FrameSummary {
            mode: mode_out,
            gaze,
            com: self.com,
            h: self.h,
            h_valid: self.h_valid,
            rank: self.rank,
            n_detected: m,
            n_matched,
            n_rejected,
            n_forced,
            n_new,
            n_predicted,
            n_tracks: nt,
            rms_error,
            structure_variance: if var_n > 0 {
                var_sum / var_n as f64
            } else {
                f64::NAN
            },
            gaze_speed: (gaze[0] - gaze0[0]).hypot(gaze[1] - gaze0[1]),
        })
    }

    /// Basis least squares over `idx_b` (minus flagged outliers when `skip_flagged`).
    fn fit(&mut self, corners: &[[f64; 2]], skip_flagged: bool) -> Option<BasisFit> {
        self.fit_s.clear();
        self.fit_xy.clear();
        for (k, &i) in self.idx_b.iter().enumerate() {
            if skip_flagged && self.flags[k] {
                continue;
            }
            let s = self.store.s[i];
            self.fit_s.push([s[0], s[1], s[2]]);
            self.fit_xy.push(corners[self.assign[i] as usize]);
        }
        if self.fit_s.len() < self.cfg.min_basis_corners {
            return None;
        }
        self.solver.fit(&self.fit_s, &self.fit_xy, self.rank).ok()
    }

    /// flags[k] = the k-th track of idx_b (`basis_set`) or idx_a is an outlier under `fit`:
    /// dᵀ C⁻¹ d > structure_gate with C the prediction covariance.
    fn mark_outliers(&mut self, fit: &BasisFit, corners: &[[f64; 2]], basis_set: bool) {
        let r = self.r();
        let idx = if basis_set { &self.idx_b } else { &self.idx_a };
        self.flags.clear();
        for &i in idx.iter() {
            let s = vec3(&self.store.s[i]);
            let c = lstsq::prediction_cov(fit, s, &self.store.s_cov[i], r, self.rank);
            let p = lstsq::predict(&fit.h, s);
            let z = corners[self.assign[i] as usize];
            let d = Vector2::new(z[0] - p[0], z[1] - p[1]);
            let out = match mahal(&c, &d) {
                Some(m2) => m2 > self.cfg.structure_gate_chi2,
                None => true,
            };
            self.flags.push(out);
        }
    }

    /// SPEC step 8: correlate near the structure-predicted position of every track with
    /// known structure that is not matched now (missed now or for several frames).
    fn force(&mut self, fit: &BasisFit, corners: &[[f64; 2]]) -> usize {
        let cfg = &self.cfg;
        let r = cfg.measurement_sigma * cfg.measurement_sigma;
        let side2 = self.side2;
        let n = self.store.len();
        let any_free = self.det_owner.iter().any(|&o| o < 0);
        self.pairs.clear();
        if any_free {
            for i in 0..n {
                if self.assign[i] >= 0 || !self.store.s_known[i] {
                    continue;
                }
                let s = vec3(&self.store.s[i]);
                let p = lstsq::predict(&fit.h, s);
                let c = lstsq::prediction_cov(fit, s, &self.store.s_cov[i], r, self.rank);
                let Some(c_inv) = c.try_inverse() else {
                    continue;
                };
                let rad = cfg.max_force_radius;
                let tmpl = &self.store.tmpl[i * side2..(i + 1) * side2];
                let (dpatch, dvalid, owner, pairs) =
                    (&self.dpatch, &self.dvalid, &self.det_owner, &mut self.pairs);
                self.grid
                    .for_each_in_box(p[0] - rad, p[1] - rad, p[0] + rad, p[1] + rad, |j| {
                        if owner[j] >= 0 || !dvalid[j] {
                            return;
                        }
                        let d = Vector2::new(corners[j][0] - p[0], corners[j][1] - p[1]);
                        if d.dot(&d) > rad * rad || d.dot(&(c_inv * d)) > cfg.structure_gate_chi2 {
                            return;
                        }
                        let sc = patch::ncc(tmpl, &dpatch[j * side2..(j + 1) * side2]);
                        if sc >= cfg.min_correlation {
                            pairs.push(Pair {
                                score: sc,
                                track: i as u32,
                                det: j as u32,
                            });
                        }
                    });
            }
        }
        // assign among free corners only; owners of matched corners are kept
        self.pairs.sort_unstable_by(pair_order);
        let mut count = 0;
        for k in 0..self.pairs.len() {
            let Pair { track, det, .. } = self.pairs[k];
            let (i, j) = (track as usize, det as usize);
            if self.forced[i] >= 0 || self.det_owner[j] >= 0 {
                continue;
            }
            self.forced[i] = j as i64;
            self.det_owner[j] = i as i64;
            count += 1;
        }
        count
    }

    /// A track observed at z (corner j) this frame: Kalman update (or initialise the filter
    /// from two observations), template, counters, history.
    fn observe(&mut self, i: usize, j: usize, z: [f64; 2], u: [f64; 2]) -> Result<(), TrackError> {
        let r = self.r();
        let st = &mut self.store;
        if st.has_filter[i] {
            kalman::update(&mut st.x[i], &mut st.p[i], z, r)?;
        } else {
            let (x, p) = kalman::init_from_two(st.pos[i], z, u, r);
            st.x[i] = x;
            st.p[i] = p;
            st.has_filter[i] = true;
        }
        st.pos[i] = z;
        let side2 = self.side2;
        st.tmpl[i * side2..(i + 1) * side2]
            .copy_from_slice(&self.dpatch[j * side2..(j + 1) * side2]);
        st.hits[i] += 1;
        st.seen[i] += 1;
        st.missed[i] = 0;
        let f = self.cfg.history_frames;
        let hist = &mut st.hist[i * f..(i + 1) * f];
        hist.copy_within(1.., 0);
        hist[f - 1] = z;
        st.out[i] = z;
        Ok(())
    }

    fn push_track(&mut self, z: [f64; 2], j: usize) {
        let side2 = self.side2;
        let f = self.cfg.history_frames;
        let st = &mut self.store;
        st.id.push(self.next_id);
        self.next_id += 1;
        st.x.push(Vector4::zeros());
        st.p.push(Matrix4::zeros());
        st.has_filter.push(false);
        st.pos.push(z);
        st.tmpl
            .extend_from_slice(&self.dpatch[j * side2..(j + 1) * side2]);
        st.hits.push(1);
        st.seen.push(1);
        st.missed.push(0);
        let base = st.hist.len();
        st.hist.resize(base + f, [0.0; 2]);
        st.hist[base + f - 1] = z;
        st.s_known.push(false);
        st.s.push(Vector3::zeros());
        st.s_cov.push(Matrix3::zeros());
        st.info.push(Matrix3::zeros());
        st.ivec.push(Vector3::zeros());
        st.s_count.push(0);
        st.state.push(NEW);
        st.out.push(z);
    }

    /// Structure normal equations: info += Bᵀ B / r, ivec += Bᵀ (z − t) / r; solve once the
    /// corner has two or more frames.
    fn accumulate(&mut self, i: usize, z: [f64; 2], h: &[[f64; 4]; 2]) {
        let r = self.r();
        let g = if self.rank == 2 { 0.0 } else { 1.0 };
        let b =
            nalgebra::Matrix2x3::new(h[0][0], h[0][1], h[0][2] * g, h[1][0], h[1][1], h[1][2] * g);
        let d = Vector2::new(z[0] - h[0][3], z[1] - h[1][3]);
        let st = &mut self.store;
        st.info[i] += b.transpose() * b / r;
        st.ivec[i] += b.transpose() * d / r;
        st.s_count[i] += 1;
        if st.s_count[i] >= 2 {
            match lstsq::solve_structure(&st.info[i], &st.ivec[i], self.rank) {
                Some((s, cov)) => {
                    st.s[i] = s;
                    st.s_cov[i] = cov;
                    st.s_known[i] = true;
                }
                None => st.s_known[i] = false,
            }
        }
    }

    /// SPEC steps 3–4: with ≥ M corners matched in each of the last F frames, factorise the
    /// K of them nearest the fixation point (Tomasi–Kanade) and switch to AFFINE mode.
    fn try_initialise(&mut self) {
        let f = self.cfg.history_frames;
        self.idx_a.clear();
        for i in 0..self.store.len() {
            if self.store.state[i] == MATCHED && self.store.hits[i] as usize >= f {
                self.idx_a.push(i);
            }
        }
        if self.idx_a.len() < self.cfg.min_affine_corners {
            return;
        }
        {
            // the K nearest the fixation point (ties: lower id): the object under the fovea
            let st = &self.store;
            let g = self.gaze.unwrap_or(self.com);
            let d2 = |i: usize| (st.out[i][0] - g[0]).powi(2) + (st.out[i][1] - g[1]).powi(2);
            self.idx_a
                .sort_by(|&a, &b| d2(a).total_cmp(&d2(b)).then(st.id[a].cmp(&st.id[b])));
        }
        self.idx_a.truncate(self.cfg.basis_corners);
        let p = self.idx_a.len();
        self.w.clear();
        self.w.resize(2 * f * p, 0.0);
        for (col, &i) in self.idx_a.iter().enumerate() {
            for k in 0..f {
                let z = self.store.hist[i * f + k];
                self.w[(2 * k) * p + col] = z[0];
                self.w[(2 * k + 1) * p + col] = z[1];
            }
        }
        let ratio = self.cfg.degenerate_ratio;
        let Ok(mut fac) = factor::factorize(&self.w, 2 * f, p, ratio) else {
            return;
        };
        // robust start: drop corners whose trajectory the rank-r model misses by more than
        // max_affine_residual (RMS px over the 2F coordinates), e.g. background corners
        self.keep.clear();
        for col in 0..p {
            let mut ss = 0.0;
            for row in 0..2 * f {
                let m = &fac.motion[row * 3..row * 3 + 3];
                let s = &fac.structure[col * 3..col * 3 + 3];
                let fit = m[0] * s[0] + m[1] * s[1] + m[2] * s[2] + fac.centroid[row];
                ss += (self.w[row * p + col] - fit).powi(2);
            }
            self.keep
                .push((ss / (2 * f) as f64).sqrt() <= self.cfg.max_affine_residual);
        }
        let n_in = self.keep.iter().filter(|&&k| k).count();
        if n_in < self.cfg.min_affine_corners {
            return;
        }
        if n_in < p {
            self.w_in.clear();
            for row in 0..2 * f {
                for col in 0..p {
                    if self.keep[col] {
                        self.w_in.push(self.w[row * p + col]);
                    }
                }
            }
            let mut k = 0;
            let keep = &self.keep;
            self.idx_a.retain(|_| {
                k += 1;
                keep[k - 1]
            });
            let Ok(fac2) = factor::factorize(&self.w_in, 2 * f, n_in, ratio) else {
                return;
            };
            fac = fac2;
        }
        if fac.residual_rms > self.cfg.max_affine_residual {
            return;
        }
        self.store.clear_structure();
        let rank = fac.rank;
        let r = self.r();
        let mut info = Matrix3::zeros();
        for k in 0..f {
            let row = |rr: usize| &fac.motion[rr * 3..rr * 3 + 3];
            let (mx, my) = (row(2 * k), row(2 * k + 1));
            let b = nalgebra::Matrix2x3::new(mx[0], mx[1], mx[2], my[0], my[1], my[2]);
            info += b.transpose() * b / r;
        }
        for (col, &i) in self.idx_a.iter().enumerate() {
            let s = Vector3::new(
                fac.structure[col * 3],
                fac.structure[col * 3 + 1],
                fac.structure[col * 3 + 2],
            );
            let st = &mut self.store;
            st.info[i] = info;
            st.ivec[i] = info * s;
            st.s_count[i] = f as u32;
            if let Some((s2, cov)) = lstsq::solve_structure(&st.info[i], &st.ivec[i], rank) {
                st.s[i] = s2;
                st.s_cov[i] = cov;
                st.s_known[i] = true;
            }
        }
        self.rank = rank;
        let last = 2 * f - 2;
        for a in 0..2 {
            for c in 0..3 {
                self.h[a][c] = fac.motion[(last + a) * 3 + c];
            }
            self.h[a][3] = fac.centroid[last + a];
        }
        self.h_valid = true;
        self.mode = AFFINE;
    }

    /// Drop tracks that have gone unobserved too long (a track without a filter at once),
    /// compacting the store in place so ids stay in creation order.
    fn drop_stale(&mut self) {
        let n = self.store.len();
        self.keep.clear();
        for i in 0..n {
            let st = &self.store;
            let limit = if st.s_known[i] {
                self.cfg.max_missed_structured
            } else {
                self.cfg.max_missed
            };
            let drop = (!st.has_filter[i] && st.missed[i] >= 1) || st.missed[i] > limit;
            self.keep.push(!drop);
        }
        let side2 = self.side2;
        let f = self.cfg.history_frames;
        let st = &mut self.store;
        let mut w = 0usize;
        for rd in 0..n {
            if !self.keep[rd] {
                continue;
            }
            if w != rd {
                st.id[w] = st.id[rd];
                st.x[w] = st.x[rd];
                st.p[w] = st.p[rd];
                st.has_filter[w] = st.has_filter[rd];
                st.pos[w] = st.pos[rd];
                st.tmpl.copy_within(rd * side2..(rd + 1) * side2, w * side2);
                st.hits[w] = st.hits[rd];
                st.seen[w] = st.seen[rd];
                st.missed[w] = st.missed[rd];
                st.hist.copy_within(rd * f..(rd + 1) * f, w * f);
                st.s_known[w] = st.s_known[rd];
                st.s[w] = st.s[rd];
                st.s_cov[w] = st.s_cov[rd];
                st.info[w] = st.info[rd];
                st.ivec[w] = st.ivec[rd];
                st.s_count[w] = st.s_count[rd];
                st.state[w] = st.state[rd];
                st.out[w] = st.out[rd];
            }
            w += 1;
        }
        st.truncate(w);
        st.tmpl.truncate(w * side2);
        st.hist.truncate(w * f);
    }
}

/// Largest ego-motion accepted per axis (px per frame): far beyond any real camera, small
/// enough that predicted positions stay finite over every track's lifetime.
pub const MAX_EGO_MOTION: f64 = 1e6;

impl Tracker {
    /// Smallest frame side (px) the core accepts: the correlation patch plus a pixel of
    /// border on each side (`patch_size + 2`).
    pub fn min_frame_side(&self) -> usize {
        self.cfg.patch_size + 2
    }

    /// Check a frame against the stream, changing nothing: at least `min_frame_side` px
    /// in each direction, the same (rows, cols) as the stream's first frame (until
    /// `reset`), and for float frames every pixel finite. `InvalidInput` saying what was
    /// expected and what came.
    pub fn check_frame(&self, img: &GreyView) -> Result<(), TrackError> {
        let (rows, cols) = img.dim();
        let side = self.min_frame_side();
        if rows < side || cols < side {
            return Err(TrackError::InvalidInput(format!(
                "frame {cols}x{rows} (W x H) is too small: at least {side}x{side} px needed \
                 for patch_size={}",
                self.cfg.patch_size
            )));
        }
        if let Some((r0, c0)) = self.frame_dim {
            if (r0, c0) != (rows, cols) {
                return Err(TrackError::InvalidInput(format!(
                    "frame size changed from {c0}x{r0} to {cols}x{rows} (W x H); call reset() \
                     to start a new stream"
                )));
            }
        }
        if let GreyView::F32(a) = img {
            if let Some(v) = a.iter().find(|v| !v.is_finite()) {
                return Err(TrackError::InvalidInput(format!(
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
        if !u.iter().all(|v| v.is_finite() && v.abs() <= MAX_EGO_MOTION) {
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

fn vec3(s: &Vector3<f64>) -> [f64; 3] {
    [s[0], s[1], s[2]]
}

fn mean_xy(it: impl Iterator<Item = [f64; 2]>) -> [f64; 2] {
    let mut s = [0.0; 2];
    let mut n = 0usize;
    for z in it {
        s[0] += z[0];
        s[1] += z[1];
        n += 1;
    }
    [s[0] / n as f64, s[1] / n as f64]
}

/// dᵀ C⁻¹ d for a 2×2 covariance; None if C is singular.
fn mahal(c: &Matrix2<f64>, d: &Vector2<f64>) -> Option<f64> {
    c.try_inverse().map(|ci| d.dot(&(ci * d)))
}

/// Best pairs first; ties by lower track, then lower corner.
fn pair_order(a: &Pair, b: &Pair) -> std::cmp::Ordering {
    b.score
        .total_cmp(&a.score)
        .then(a.track.cmp(&b.track))
        .then(a.det.cmp(&b.det))
}

/// One-to-one assignment by score: assign[i] = corner of track i or −1; det_owner[j] likewise.
fn greedy_assign(
    pairs: &mut [Pair],
    n: usize,
    m: usize,
    assign: &mut Vec<i64>,
    det_owner: &mut Vec<i64>,
) {
    assign.clear();
    assign.resize(n, -1);
    det_owner.clear();
    det_owner.resize(m, -1);
    pairs.sort_unstable_by(pair_order);
    for p in pairs.iter() {
        let (i, j) = (p.track as usize, p.det as usize);
        if assign[i] >= 0 || det_owner[j] >= 0 {
            continue;
        }
        assign[i] = j as i64;
        det_owner[j] = i as i64;
    }
}
