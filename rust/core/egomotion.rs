//! Ego-motion from the image: the translation of the fovea's surround between two
//! consecutive frames, by block matching on a small pyramid (SPEC, "What the paper
//! assumes away").
//!
//! Each frame is reduced to four levels: level 1 samples the frame at a stride `s` (a
//! power of two, so that level 1 is at most [`LEVEL1_WIDTH`] px wide; each sample the mean
//! of a 2×2 pixel cell), levels 2–4 halve it by 2×2 means. Between the previous and the
//! current frame:
//!
//! 1. **Global search** on level 4 (stride 8s): every integer displacement within
//!    ±`max_shift`, scored by the mean absolute difference over the overlap outside the
//!    fovea (the exclusion box); then ±1 on levels 3 and 2.
//! 2. **Blocks** on level 1: `n_blocks` textured 16×16 blocks of the previous frame
//!    outside the fovea (texture measured on level 2), the most textured of each of 4×4
//!    regions in turn, each start from the best of three predictions (the global vector,
//!    last frame's vector, zero), descend a large then a small diamond (SAD, early stop
//!    when the block already matches to half a grey level per pixel), refine to half a
//!    pixel on bilinear samples, then below it by an equiangular (V) fit per axis through
//!    the SADs half a pixel either side (`v_fit`).
//! 3. **Consensus**: the mode of the block vectors (the vector with the most others
//!    within `inlier_px` level-1 px on both axes), and the similarity (translation,
//!    rotation, scale) through each pair of the first [`PAIR_VOTES`] votes at least two
//!    blocks apart (turning and scaling by at most [`MAX_SIM`] a frame): the hypothesis most votes agree with
//!    within the band (the mode on a tie) gives the first inliers. A similarity is
//!    fitted to the inliers by least squares in closed form (`Similarity::fit`), the
//!    votes within the band of the fit become the inliers, and it is refitted,
//!    [`SIM_ROUNDS`] times. Its value at the fovea's centre (the exclusion box's; the
//!    frame's without one), times `s`, is the image motion of the background there
//!    (`motion`), with the similarity's `scale` and `rotation` about that `centre`. A
//!    rolling camera moves the surround's blocks by roll × radius: the mean of the mode's
//!    band would be the motion of wherever that band's blocks sit, not of the fovea.
//!    Inliers spread by less than one block (RMS) fit a translation only. Confidence =
//!    inliers / blocks; fewer than `min_inliers` inliers is no estimate (`valid` false),
//!    and the global vector is then the fallback (`global_motion`).
//!
//! The tracker gives each track the similarity's motion at its own position
//! (`track::MotionField`). Grey levels are stored as f32 and SADs summed in f64: for 8-bit
//! frames every value is a multiple of 1/256 and every SAD exact, and the similarity is
//! the same floating-point operations in the same order, so the NumPy twin
//! (`affinetrack.reference.egomotion`) gives the same estimate bit for bit. Buffers are
//! reused: after the first frame nothing is allocated.

use crate::core::patch::GreyView;

/// Level 1 is at most this wide (px): the stride doubles until it is.
pub const LEVEL1_WIDTH: usize = 320;
/// Side of a level-1 block (px).
pub const BLOCK: usize = 16;
/// Pyramid levels (1 = finest).
pub const LEVELS: usize = 4;
/// Refits of the similarity consensus after the first fit.
pub const SIM_ROUNDS: usize = 2;
/// Largest |σ| and |ω| (per frame) of a similarity hypothesis from a pair of votes.
pub const MAX_SIM: f64 = 0.05;
/// Pair hypotheses come from the first this many votes (the blocks' round-robin order over
/// the regions), so that the consensus costs O(n) for any `n_blocks`.
pub const PAIR_VOTES: usize = 32;
/// Blocks are spread over REGIONS × REGIONS parts of the frame.
const REGIONS: usize = 4;
/// Early stop of the diamond search: SAD per pixel below this (grey levels).
const EARLY_STOP: f64 = 0.5;
/// A block's texture (mean absolute gradient, grey levels) must reach this to vote.
const MIN_TEXTURE: f64 = 1.0;
/// Iterations of the large diamond before it stops.
const MAX_DIAMOND_STEPS: usize = 64;

const LDSP: [(i64, i64); 8] = [
    (0, -2),
    (-1, -1),
    (1, -1),
    (-2, 0),
    (2, 0),
    (-1, 1),
    (1, 1),
    (0, 2),
];
const SDSP: [(i64, i64); 4] = [(0, -1), (-1, 0), (1, 0), (0, 1)];
const HALF: [(i64, i64); 8] = [
    (-1, -1),
    (0, -1),
    (1, -1),
    (-1, 0),
    (1, 0),
    (-1, 1),
    (0, 1),
    (1, 1),
];

/// The estimator's parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct EgoParams {
    /// Largest image motion searched per axis (px per frame).
    pub max_shift: f64,
    /// Blocks that vote.
    pub n_blocks: usize,
    /// Inlier band around the median vote (level-1 px, per axis).
    pub inlier_px: f64,
    /// Inliers needed for an estimate.
    pub min_inliers: usize,
}

impl Default for EgoParams {
    fn default() -> Self {
        EgoParams {
            max_shift: 96.0,
            n_blocks: 32,
            inlier_px: 1.0,
            min_inliers: 6,
        }
    }
}

impl EgoParams {
    /// `Err` naming the first bad parameter.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.max_shift.is_finite() && self.max_shift >= 1.0 && self.max_shift <= 4096.0) {
            return Err(format!(
                "max_shift must be in [1, 4096] px; got {}",
                self.max_shift
            ));
        }
        if !(1..=4096).contains(&self.n_blocks) {
            return Err(format!(
                "n_blocks must be in [1, 4096]; got {}",
                self.n_blocks
            ));
        }
        if !(self.inlier_px.is_finite() && self.inlier_px > 0.0 && self.inlier_px <= 64.0) {
            return Err(format!(
                "inlier_px must be in (0, 64]; got {}",
                self.inlier_px
            ));
        }
        if self.min_inliers < 1 || self.min_inliers > self.n_blocks {
            return Err(format!(
                "min_inliers must be in [1, n_blocks={}]; got {}",
                self.n_blocks, self.min_inliers
            ));
        }
        Ok(())
    }
}

/// One frame's estimate.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EgoEstimate {
    /// Image motion of the background since the previous frame (px, x then y); zero
    /// without an estimate. The camera's displacement `u` is minus this.
    pub motion: [f64; 2],
    /// The global search's vector (px, level-2 resolution: 4s px), the fallback when
    /// the blocks do not agree; zero without a previous frame.
    pub global_motion: [f64; 2],
    /// Whether the global search ran (a previous frame of the same size).
    pub has_global: bool,
    /// Inliers / voting blocks (0 without an estimate).
    pub confidence: f64,
    /// Blocks that voted.
    pub n_blocks: usize,
    /// Blocks that agreed with the consensus.
    pub n_inliers: usize,
    /// Whether there was an estimate (a previous frame of the same size, enough inliers).
    pub valid: bool,
    /// The similarity's scale change σ and rotation ω (radians) per frame about `centre`
    /// (px: the fovea's centre, or the frame's): the background moves at p by
    /// `motion` + σ (p − centre) + ω (p − centre)⊥, (x, y)⊥ = (−y, x). Zero without an
    /// estimate.
    pub scale: f64,
    pub rotation: f64,
    pub centre: [f64; 2],
}

/// One pyramid level, row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Level {
    pub w: usize,
    pub h: usize,
    pub data: Vec<f32>,
}

impl Level {
    #[inline]
    fn at(&self, x: usize, y: usize) -> f64 {
        self.data[y * self.w + x] as f64
    }

    /// Level `l + 1` of `self` (2×2 means), into `out`.
    fn halve_into(&self, out: &mut Level) {
        out.w = self.w / 2;
        out.h = self.h / 2;
        out.data.clear();
        for y in 0..out.h {
            let (r0, r1) = (2 * y * self.w, (2 * y + 1) * self.w);
            for x in 0..out.w {
                let s = self.data[r0 + 2 * x] as f64
                    + self.data[r0 + 2 * x + 1] as f64
                    + self.data[r1 + 2 * x] as f64
                    + self.data[r1 + 2 * x + 1] as f64;
                out.data.push((s * 0.25) as f32);
            }
        }
    }
}

/// The level-1 stride for a frame `cols` px wide: the smallest power of two with
/// `cols / s ≤ LEVEL1_WIDTH`.
pub fn level1_stride(cols: usize) -> usize {
    let mut s = 1;
    while cols / s > LEVEL1_WIDTH {
        s *= 2;
    }
    s
}

/// Level 1 of a frame at stride `s`: sample (x, y) is the frame's pixel (s·x, s·y) for
/// s = 1, else the mean of the 2×2 cell at (s·x + s/2 − 1, s·y + s/2 − 1).
pub fn level1_into(img: &GreyView, s: usize, out: &mut Level) {
    let (rows, cols) = img.dim();
    out.w = cols / s;
    out.h = rows / s;
    out.data.clear();
    let o = (s / 2).saturating_sub(1);
    macro_rules! fill {
        ($get:expr) => {{
            let get = $get;
            if s == 1 {
                for y in 0..out.h {
                    for x in 0..out.w {
                        out.data.push(get(y, x) as f32);
                    }
                }
            } else {
                for y in 0..out.h {
                    let (y0, y1) = (s * y + o, s * y + o + 1);
                    for x in 0..out.w {
                        let (x0, x1) = (s * x + o, s * x + o + 1);
                        let v = get(y0, x0) + get(y0, x1) + get(y1, x0) + get(y1, x1);
                        out.data.push((v * 0.25) as f32);
                    }
                }
            }
        }};
    }
    // a C-contiguous frame is read through its slice (no per-pixel index check)
    match img {
        GreyView::U8(a) => match a.as_slice() {
            Some(sl) => fill!(|y: usize, x: usize| sl[y * cols + x] as f64),
            None => fill!(|y: usize, x: usize| a[(y, x)] as f64),
        },
        GreyView::F32(a) => match a.as_slice() {
            Some(sl) => fill!(|y: usize, x: usize| sl[y * cols + x] as f64),
            None => fill!(|y: usize, x: usize| a[(y, x)] as f64),
        },
    }
}

/// A pyramid of [`LEVELS`] levels (index 0 = level 1).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Pyramid {
    pub stride: usize,
    pub levels: [Level; LEVELS],
}

impl Pyramid {
    /// Levels 2–4 from level 1 (already in `levels[0]`).
    pub fn rebuild_upper(&mut self) {
        for l in 1..LEVELS {
            let (lo, hi) = self.levels.split_at_mut(l);
            lo[l - 1].halve_into(&mut hi[0]);
        }
    }

    fn build(&mut self, img: &GreyView) {
        self.stride = level1_stride(img.dim().1);
        level1_into(img, self.stride, &mut self.levels[0]);
        self.rebuild_upper();
    }

    fn same_shape(&self, other: &Pyramid) -> bool {
        self.stride == other.stride
            && self.levels[0].w == other.levels[0].w
            && self.levels[0].h == other.levels[0].h
    }
}

/// An exclusion box on one level: [x0, x1) × [y0, y1) in that level's samples.
#[derive(Clone, Copy, Debug)]
struct Box4 {
    x0: i64,
    y0: i64,
    x1: i64,
    y1: i64,
}

impl Box4 {
    fn scaled(b: Option<[f64; 4]>, stride: f64) -> Option<Box4> {
        b.map(|b| Box4 {
            x0: (b[0] / stride).floor() as i64,
            y0: (b[1] / stride).floor() as i64,
            x1: (b[2] / stride).ceil() as i64,
            y1: (b[3] / stride).ceil() as i64,
        })
    }
    fn overlaps(&self, x0: i64, y0: i64, x1: i64, y1: i64) -> bool {
        x0 < self.x1 && x1 > self.x0 && y0 < self.y1 && y1 > self.y0
    }
}

/// Σ |a − b| over two equal-length rows, in eight f32 lanes (vectorised) summed in f64.
/// Exact for 8-bit frames: every level value is a multiple of 1/256 below 256 and a
/// lane holds at most a few thousand of them, well inside f32's 24 bits.
#[inline]
fn sad_row(a: &[f32], b: &[f32]) -> f64 {
    let mut lanes = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            lanes[k] += (x[k] - y[k]).abs();
        }
    }
    let mut s: f64 = lanes.iter().map(|&v| v as f64).sum();
    for (x, y) in ra.iter().zip(rb) {
        s += (*x as f64 - *y as f64).abs();
    }
    s
}

/// Mean absolute difference prev(x, y) − cur(x + dx, y + dy) over the overlap outside
/// `ex` (previous-frame coordinates); None when fewer than `min_count` samples count.
fn global_mad(
    prev: &Level,
    cur: &Level,
    d: (i64, i64),
    ex: Option<Box4>,
    min_count: usize,
) -> Option<f64> {
    let (w, h) = (prev.w as i64, prev.h as i64);
    let (xa, xb) = (0.max(-d.0), w.min(w - d.0));
    let (ya, yb) = (0.max(-d.1), h.min(h - d.1));
    let (mut sum, mut n) = (0.0f64, 0usize);
    let mut row = |y: i64, x0: i64, x1: i64| {
        if x1 <= x0 {
            return;
        }
        let pr = &prev.data[(y * w + x0) as usize..(y * w + x1) as usize];
        let c0 = ((y + d.1) * cur.w as i64 + x0 + d.0) as usize;
        sum += sad_row(pr, &cur.data[c0..c0 + pr.len()]);
        n += pr.len();
    };
    for y in ya..yb {
        match ex {
            Some(e) if y >= e.y0 && y < e.y1 => {
                row(y, xa, xb.min(e.x0));
                row(y, xa.max(e.x1), xb);
            }
            _ => row(y, xa, xb),
        }
    }
    (n >= min_count && n > 0).then(|| sum / n as f64)
}

/// The best displacement within ±1 of `c` on level index `l` (global mean absolute
/// difference, outside the fovea when `use_ex`); `c` when none counts.
fn refine(
    prev: &Pyramid,
    cur: &Pyramid,
    l: usize,
    c: (i64, i64),
    exclude: Option<[f64; 4]>,
    use_ex: bool,
) -> (i64, i64) {
    let (p, q) = (&prev.levels[l], &cur.levels[l]);
    let ex = if use_ex {
        Box4::scaled(exclude, prev.stride as f64 * (1 << l) as f64)
    } else {
        None
    };
    let min_count = (p.w * p.h).div_ceil(4).max(16);
    let mut g = (f64::INFINITY, c);
    for dy in -1..=1 {
        for dx in -1..=1 {
            let d = (c.0 + dx, c.1 + dy);
            if let Some(m) = global_mad(p, q, d, ex, min_count) {
                if m < g.0 {
                    g = (m, d);
                }
            }
        }
    }
    g.1
}

/// Samples of a level outside `ex`.
fn count_outside(l: &Level, ex: Option<Box4>) -> usize {
    match ex {
        None => l.w * l.h,
        Some(b) => {
            let cx = (b.x1.min(l.w as i64) - b.x0.max(0)).max(0) as usize;
            let cy = (b.y1.min(l.h as i64) - b.y0.max(0)).max(0) as usize;
            l.w * l.h - cx * cy
        }
    }
}

/// The ego-motion estimator: the previous frame's pyramid and vector, and scratch.
#[derive(Clone, Debug, Default)]
pub struct EgoMotion {
    pub params: EgoParams,
    /// The previous frame's pyramid (None before the first frame).
    pub prev: Option<Pyramid>,
    /// The previous estimate in level-1 px (zero without one).
    pub prev_vector: [f64; 2],
    /// Holds the pyramid before the previous one after `estimate` (reused as scratch).
    cur: Pyramid,
    /// What `undo` restores: whether a previous frame existed, and its vector.
    undo: Option<(bool, [f64; 2])>,
    /// (texture, x, y, rank in its region) of the voting blocks.
    blocks: Vec<(f64, usize, usize, usize)>,
    votes: Vec<[f64; 2]>,
    /// Level-1 centre of each vote's block.
    vpos: Vec<[f64; 2]>,
    /// Inlier flag of each vote (scratch).
    inl: Vec<bool>,
}

/// The background's motion field v(p) = v̄ + σ (p − p̄) + ω (p − p̄)⊥ (level-1 px), with
/// (x, y)⊥ = (−y, x): a small rotation ω and scale change σ about the inliers' centroid p̄.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    pub centroid: [f64; 2],
    pub mean: [f64; 2],
    pub scale: f64,
    pub rotation: f64,
}

impl Similarity {
    /// The motion at p.
    pub fn at(&self, p: [f64; 2]) -> [f64; 2] {
        let (dx, dy) = (p[0] - self.centroid[0], p[1] - self.centroid[1]);
        [
            self.mean[0] + self.scale * dx - self.rotation * dy,
            self.mean[1] + self.scale * dy + self.rotation * dx,
        ]
    }

    /// The similarity through votes i and j (exact at both), or None when they are less
    /// than √min_d2 apart or it turns or scales by more than [`MAX_SIM`].
    pub fn through(
        votes: &[[f64; 2]],
        pos: &[[f64; 2]],
        i: usize,
        j: usize,
        min_d2: f64,
    ) -> Option<Similarity> {
        let (px, py) = (pos[j][0] - pos[i][0], pos[j][1] - pos[i][1]);
        let d2 = px * px + py * py;
        if d2 < min_d2 {
            return None;
        }
        let (ux, uy) = (votes[j][0] - votes[i][0], votes[j][1] - votes[i][1]);
        let (scale, rotation) = ((ux * px + uy * py) / d2, (uy * px - ux * py) / d2);
        if scale.abs() > MAX_SIM || rotation.abs() > MAX_SIM {
            return None;
        }
        Some(Similarity {
            centroid: pos[i],
            mean: votes[i],
            scale,
            rotation,
        })
    }

    /// Least squares over the votes flagged in `inl` (k of them, k >= 1): with centred
    /// positions d and vectors dv, σ = Σ d·dv / Σ |d|², ω = Σ d × dv / Σ |d|²; a
    /// translation only (σ = ω = 0) when Σ |d|² < k · BLOCK².
    pub fn fit(votes: &[[f64; 2]], pos: &[[f64; 2]], inl: &[bool], k: usize) -> Similarity {
        let (mut px, mut py, mut vx, mut vy) = (0.0, 0.0, 0.0, 0.0);
        for i in (0..votes.len()).filter(|&i| inl[i]) {
            px += pos[i][0];
            py += pos[i][1];
            vx += votes[i][0];
            vy += votes[i][1];
        }
        let kf = k as f64;
        let (px, py, vx, vy) = (px / kf, py / kf, vx / kf, vy / kf);
        let (mut ss, mut sa, mut sb) = (0.0, 0.0, 0.0);
        for i in (0..votes.len()).filter(|&i| inl[i]) {
            let (dx, dy) = (pos[i][0] - px, pos[i][1] - py);
            let (ux, uy) = (votes[i][0] - vx, votes[i][1] - vy);
            ss += dx * dx + dy * dy;
            sa += dx * ux + dy * uy;
            sb += dx * uy - dy * ux;
        }
        let (scale, rotation) = if ss >= kf * (BLOCK * BLOCK) as f64 {
            (sa / ss, sb / ss)
        } else {
            (0.0, 0.0)
        };
        Similarity {
            centroid: [px, py],
            mean: [vx, vy],
            scale,
            rotation,
        }
    }
}

impl EgoMotion {
    /// An estimator that has seen no frame; `Err` for bad parameters.
    pub fn new(params: EgoParams) -> Result<EgoMotion, String> {
        params.validate()?;
        Ok(EgoMotion {
            params,
            ..Default::default()
        })
    }

    /// Forget the previous frame.
    pub fn reset(&mut self) {
        self.prev = None;
        self.prev_vector = [0.0; 2];
        self.undo = None;
    }

    /// Take back the last `estimate` (for a frame the tracker then rejected): the
    /// estimator is as it was before it. Only the last call can be taken back; a second
    /// `undo` does nothing.
    pub fn undo(&mut self) {
        if let Some((had_prev, v)) = self.undo.take() {
            if had_prev {
                if let Some(p) = self.prev.as_mut() {
                    std::mem::swap(p, &mut self.cur);
                }
            } else {
                self.prev = None;
            }
            self.prev_vector = v;
        }
    }

    /// The estimate between the previous frame and `img` (which then becomes the previous
    /// frame). `exclude` = (x0, y0, x1, y1) in px: the fovea, left out of the estimate
    /// unless too little remains outside it.
    pub fn estimate(&mut self, img: &GreyView, exclude: Option<[f64; 4]>) -> EgoEstimate {
        self.undo = Some((self.prev.is_some(), self.prev_vector));
        self.cur.build(img);
        let old = self.prev.take();
        let out = match &old {
            Some(prev) if prev.same_shape(&self.cur) => self.compare(prev, exclude),
            _ => EgoEstimate::default(),
        };
        // the current pyramid becomes the previous one; the old one stays in `cur`, for
        // `undo` and to reuse its buffers next frame
        let now = std::mem::replace(&mut self.cur, old.unwrap_or_default());
        let s = now.stride as f64;
        self.prev = Some(now);
        self.prev_vector = if out.valid {
            [out.motion[0] / s, out.motion[1] / s]
        } else {
            [0.0; 2]
        };
        out
    }

    fn compare(&mut self, prev: &Pyramid, exclude: Option<[f64; 4]>) -> EgoEstimate {
        let cur = &self.cur;
        let s = prev.stride as f64;
        let top = LEVELS - 1;
        let (p4, c4) = (&prev.levels[top], &cur.levels[top]);
        if p4.w < 4 || p4.h < 4 {
            return EgoEstimate::default();
        }
        // 1. global: full search on level 4, then ±1 on level 3
        let stride_top = s * (1 << top) as f64;
        let mut ex = Box4::scaled(exclude, stride_top);
        let min_count = (p4.w * p4.h).div_ceil(4).max(16);
        if count_outside(p4, ex) < min_count {
            ex = None;
        }
        let r = (self.params.max_shift / stride_top).ceil() as i64;
        let mut best = (f64::INFINITY, (0i64, 0i64));
        for dy in -r..=r {
            for dx in -r..=r {
                if let Some(m) = global_mad(p4, c4, (dx, dy), ex, min_count) {
                    if m < best.0 {
                        best = (m, (dx, dy));
                    }
                }
            }
        }
        let mut d = best.1;
        for l in (1..top).rev() {
            d = refine(prev, cur, l, (2 * d.0, 2 * d.1), exclude, ex.is_some());
        }
        let glob = (2 * d.0, 2 * d.1); // level-1 px
        let fallback = EgoEstimate {
            global_motion: [s * glob.0 as f64, s * glob.1 as f64],
            has_global: true,
            ..Default::default()
        };
        // 2. blocks on level 1
        let (p1, c1) = (&prev.levels[0], &cur.levels[0]);
        select_blocks(
            &mut self.blocks,
            &self.params,
            p1,
            &prev.levels[1],
            Box4::scaled(exclude, s),
        );
        let rmax = (self.params.max_shift / s).ceil() as i64 + 2;
        let pv = (
            self.prev_vector[0].round() as i64,
            self.prev_vector[1].round() as i64,
        );
        self.votes.clear();
        self.vpos.clear();
        let half = (BLOCK / 2) as f64;
        for &(_, bx, by, _) in &self.blocks {
            let v = block_vector(p1, c1, bx, by, [glob, pv, (0, 0)], rmax);
            if let Some(v) = v {
                self.votes.push(v);
                self.vpos.push([bx as f64 + half, by as f64 + half]);
            }
        }
        // 3. consensus
        let n = self.votes.len();
        if n < self.params.min_inliers {
            return EgoEstimate {
                n_blocks: n,
                ..fallback
            };
        }
        let band = self.params.inlier_px;
        let near =
            |a: &[f64; 2], b: &[f64; 2]| (a[0] - b[0]).abs() <= band && (a[1] - b[1]).abs() <= band;
        // the mode: the vote with the most votes within the band (the first on a tie)
        let (mut best, mut best_n) = (0usize, 0usize);
        for (i, v) in self.votes.iter().enumerate() {
            let c = self.votes.iter().filter(|w| near(v, w)).count();
            if c > best_n {
                (best, best_n) = (i, c);
            }
        }
        // hypotheses: the mode (a translation), then the similarity through each pair of
        // votes at least two blocks apart; the one most votes agree with (the mode on a
        // tie, then the first pair)
        let mut hyp = Similarity {
            centroid: [0.0; 2],
            mean: self.votes[best],
            scale: 0.0,
            rotation: 0.0,
        };
        let (votes, vpos) = (&self.votes, &self.vpos);
        // vote m agrees with similarity h: within the band of h's value at its block
        let agrees = |h: &Similarity, m: usize| near(&votes[m], &h.at(vpos[m]));
        let min_d2 = (4 * BLOCK * BLOCK) as f64;
        let np = n.min(PAIR_VOTES);
        for i in 0..np {
            for j in i + 1..np {
                let Some(h) = Similarity::through(votes, vpos, i, j, min_d2) else {
                    continue;
                };
                let c = (0..n).filter(|&m| agrees(&h, m)).count();
                if c > best_n {
                    (hyp, best_n) = (h, c);
                }
            }
        }
        self.inl.clear();
        self.inl.extend((0..n).map(|m| agrees(&hyp, m)));
        let mut k = self.inl.iter().filter(|&&b| b).count();
        if k < self.params.min_inliers {
            return EgoEstimate {
                n_blocks: n,
                n_inliers: k,
                ..fallback
            };
        }
        let mut fit = Similarity::fit(votes, vpos, &self.inl, k);
        for _ in 0..SIM_ROUNDS {
            let k2 = (0..n).filter(|&m| agrees(&fit, m)).count();
            if k2 < self.params.min_inliers {
                break;
            }
            for (m, on) in self.inl.iter_mut().enumerate() {
                *on = agrees(&fit, m);
            }
            k = k2;
            fit = Similarity::fit(votes, vpos, &self.inl, k);
        }
        let (q, centre) = match exclude {
            Some(e) => {
                let c = [0.5 * (e[0] + e[2]), 0.5 * (e[1] + e[3])];
                ([c[0] / s, c[1] / s], c)
            }
            None => {
                let q = [0.5 * p1.w as f64, 0.5 * p1.h as f64];
                (q, [s * q[0], s * q[1]])
            }
        };
        let m = fit.at(q);
        EgoEstimate {
            motion: [s * m[0], s * m[1]],
            scale: fit.scale,
            rotation: fit.rotation,
            centre,
            confidence: k as f64 / n as f64,
            n_blocks: n,
            n_inliers: k,
            valid: true,
            ..fallback
        }
    }
}

/// The `n_blocks` most textured blocks of level 1 outside `ex` (all blocks when fewer
/// than `min_inliers` lie outside it), by texture, then scan order.
fn select_blocks(
    blocks: &mut Vec<(f64, usize, usize, usize)>,
    params: &EgoParams,
    p1: &Level,
    p2: &Level,
    ex: Option<Box4>,
) {
    let b = BLOCK;
    let m = b / 2;
    blocks.clear();
    for pass in 0..2 {
        let ex = if pass == 0 { ex } else { None };
        let mut by = m;
        while by + b + m <= p1.h {
            let mut bx = m;
            while bx + b + m <= p1.w {
                let (x0, y0) = (bx as i64, by as i64);
                let outside = ex.is_none_or(|e| !e.overlaps(x0, y0, x0 + b as i64, y0 + b as i64));
                if outside {
                    // texture measured on level 2 (a quarter of the samples)
                    let (h2, t) = (b / 2, texture(p2, bx / 2, by / 2, b / 2));
                    if t >= MIN_TEXTURE * (2 * h2 * (h2 - 1)) as f64 {
                        blocks.push((t, bx, by, 0));
                    }
                }
                bx += b;
            }
            by += b;
        }
        if blocks.len() >= params.min_inliers || ex.is_none() {
            break;
        }
        blocks.clear();
    }
    // most textured first, ties in scan order (the sorts are stable); then round-robin
    // over a 4×4 grid of regions (each region's best, then each one's second, ...), so
    // that one textured thing (an occluder, a poster) cannot fill the whole vote
    blocks.sort_by(|a, c| c.0.total_cmp(&a.0));
    let mut count = [0usize; REGIONS * REGIONS];
    for b in blocks.iter_mut() {
        let r = (b.2 * REGIONS / p1.h.max(1)) * REGIONS + b.1 * REGIONS / p1.w.max(1);
        b.3 = count[r];
        count[r] += 1;
    }
    blocks.sort_by_key(|b| b.3);
    blocks.truncate(params.n_blocks);
}

/// Sum of absolute horizontal and vertical differences inside the `side`² square at
/// (bx, by).
fn texture(l: &Level, bx: usize, by: usize, side: usize) -> f64 {
    let mut t = 0.0;
    for y in by..by + side {
        for x in bx..bx + side {
            let v = l.at(x, y);
            if x + 1 < bx + side {
                t += (l.at(x + 1, y) - v).abs();
            }
            if y + 1 < by + side {
                t += (l.at(x, y + 1) - v).abs();
            }
        }
    }
    t
}

/// SAD of the block at (bx, by) of `p` against `c` displaced by d (level px); +∞ when the
/// displaced block leaves `c` or |d| > rmax on an axis.
fn sad(p: &Level, c: &Level, bx: usize, by: usize, d: (i64, i64), rmax: i64) -> f64 {
    if d.0.abs() > rmax || d.1.abs() > rmax {
        return f64::INFINITY;
    }
    let (x0, y0) = (bx as i64 + d.0, by as i64 + d.1);
    if x0 < 0 || y0 < 0 || x0 + BLOCK as i64 > c.w as i64 || y0 + BLOCK as i64 > c.h as i64 {
        return f64::INFINITY;
    }
    let (x0, y0) = (x0 as usize, y0 as usize);
    let mut s = 0.0f64;
    for y in 0..BLOCK {
        let pr = &p.data[(by + y) * p.w + bx..(by + y) * p.w + bx + BLOCK];
        s += sad_row(
            pr,
            &c.data[(y0 + y) * c.w + x0..(y0 + y) * c.w + x0 + BLOCK],
        );
    }
    s
}

/// SAD against the bilinear half-pixel sample of `c` at d + h/2 (h ∈ {−1, 0, 1}²); +∞
/// when a sample leaves `c`.
fn sad_half(p: &Level, c: &Level, bx: usize, by: usize, d: (i64, i64), h: (i64, i64)) -> f64 {
    let (x0, y0) = (bx as i64 + d.0, by as i64 + d.1);
    let (xl, xh) = (x0 + h.0.min(0), x0 + BLOCK as i64 - 1 + h.0.max(0));
    let (yl, yh) = (y0 + h.1.min(0), y0 + BLOCK as i64 - 1 + h.1.max(0));
    if xl < 0 || yl < 0 || xh >= c.w as i64 || yh >= c.h as i64 {
        return f64::INFINITY;
    }
    let (x0, y0) = (x0 as usize, y0 as usize);
    let (ox, oy) = (x0 as i64 + h.0, y0 as i64 + h.1);
    let (ox, oy) = (ox as usize, oy as usize);
    let mut s = 0.0f64;
    for y in 0..BLOCK {
        let pr = &p.data[(by + y) * p.w + bx..][..BLOCK];
        let r0 = &c.data[(y0 + y) * c.w + x0..][..BLOCK];
        let rx = &c.data[(y0 + y) * c.w + ox..][..BLOCK];
        let ry = &c.data[(oy + y) * c.w + x0..][..BLOCK];
        let rxy = &c.data[(oy + y) * c.w + ox..][..BLOCK];
        match (h.0 != 0, h.1 != 0) {
            (true, false) => {
                for k in 0..BLOCK {
                    let v = (r0[k] as f64 + rx[k] as f64) * 0.5;
                    s += (pr[k] as f64 - v).abs();
                }
            }
            (false, true) => {
                for k in 0..BLOCK {
                    let v = (r0[k] as f64 + ry[k] as f64) * 0.5;
                    s += (pr[k] as f64 - v).abs();
                }
            }
            _ => {
                for k in 0..BLOCK {
                    let v = (r0[k] as f64 + rx[k] as f64 + ry[k] as f64 + rxy[k] as f64) * 0.25;
                    s += (pr[k] as f64 - v).abs();
                }
            }
        }
    }
    s
}

/// One block's motion vector (level-1 px): the best of the predictions, a large-diamond
/// descent, one small-diamond step, a half-pixel step, a V fit per axis. None
/// when no prediction lies inside the frame.
fn block_vector(
    p: &Level,
    c: &Level,
    bx: usize,
    by: usize,
    starts: [(i64, i64); 3],
    rmax: i64,
) -> Option<[f64; 2]> {
    let mut best = (f64::INFINITY, (0i64, 0i64));
    for d in starts {
        let v = sad(p, c, bx, by, d, rmax);
        if v < best.0 {
            best = (v, d);
        }
    }
    if !best.0.is_finite() {
        return None;
    }
    // one step of a search pattern around the current best: the first strictly better
    // offset in pattern order wins
    let step = |best: &mut (f64, (i64, i64)), pattern: &[(i64, i64)]| {
        let centre = best.1;
        for &(dx, dy) in pattern {
            let d = (centre.0 + dx, centre.1 + dy);
            let v = sad(p, c, bx, by, d, rmax);
            if v < best.0 {
                *best = (v, d);
            }
        }
        best.1 != centre
    };
    let stop = EARLY_STOP * (BLOCK * BLOCK) as f64;
    if best.0 > stop {
        for _ in 0..MAX_DIAMOND_STEPS {
            if !step(&mut best, &LDSP) {
                break;
            }
        }
        step(&mut best, &SDSP);
    }
    let mut half = (0i64, 0i64);
    let mut s0 = best.0;
    // the SADs around the integer best at half-pixel offsets (centre: best), for the V fit
    let mut near = [[f64::NAN; 3]; 3];
    near[1][1] = best.0;
    if best.0 > 0.0 {
        for h in HALF {
            let v = sad_half(p, c, bx, by, best.1, h);
            near[(h.1 + 1) as usize][(h.0 + 1) as usize] = v;
            if v < s0 {
                s0 = v;
                half = h;
            }
        }
    }
    // sub-pixel: an equiangular (V) fit per axis through the SADs half a pixel either side
    // (from `near` where the half step computed them)
    let q2 = (2 * best.1 .0 + half.0, 2 * best.1 .1 + half.1);
    let at = |q: (i64, i64)| {
        let (rx, ry) = (q.0 - 2 * best.1 .0, q.1 - 2 * best.1 .1);
        let cached = if rx.abs() <= 1 && ry.abs() <= 1 {
            near[(ry + 1) as usize][(rx + 1) as usize]
        } else {
            f64::NAN
        };
        if cached.is_nan() {
            sad_q2(p, c, bx, by, q)
        } else {
            cached
        }
    };
    let fx = v_fit(at((q2.0 - 1, q2.1)), s0, at((q2.0 + 1, q2.1)));
    let fy = v_fit(at((q2.0, q2.1 - 1)), s0, at((q2.0, q2.1 + 1)));
    Some([
        best.1 .0 as f64 + 0.5 * half.0 as f64 + 0.5 * fx,
        best.1 .1 as f64 + 0.5 * half.1 as f64 + 0.5 * fy,
    ])
}

/// SAD at the level displacement q2 / 2 (half-pixel units: bilinear half-pixel samples
/// where q2 is odd); +∞ when a sample leaves `c`.
fn sad_q2(p: &Level, c: &Level, bx: usize, by: usize, q2: (i64, i64)) -> f64 {
    let d = (q2.0.div_euclid(2), q2.1.div_euclid(2));
    let h = (q2.0.rem_euclid(2), q2.1.rem_euclid(2));
    if h == (0, 0) {
        sad(p, c, bx, by, d, i64::MAX)
    } else {
        sad_half(p, c, bx, by, d, h)
    }
}

/// The minimum of a V (equal slopes, the shape of a SAD near its minimum) through the
/// samples `m`, `s0`, `p` at −1, 0, +1: δ = (m − p) / (2 (max(m, p) − s0)), clamped to
/// ±0.5 (sample units); 0 when a sample is off the level or the samples are flat.
fn v_fit(m: f64, s0: f64, p: f64) -> f64 {
    if !(m.is_finite() && p.is_finite()) {
        return 0.0;
    }
    let den = m.max(p) - s0; // finite: the three samples are
    if den <= 0.0 {
        return 0.0;
    }
    (0.5 * (m - p) / den).clamp(-0.5, 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::test_rng::Lcg;
    use ndarray::Array2;

    /// A random blob texture of cells of 2–16 px, cropped at (M − dx, M − dy) from a
    /// canvas: an exact integer shift of the frame's content by (dx, dy).
    fn frame(w: usize, h: usize, dx: f64, dy: f64) -> Array2<u8> {
        const M: usize = 100;
        let mut rng = Lcg(7);
        let (cw, ch) = (w + 2 * M, h + 2 * M);
        let mut canvas = Array2::<f64>::from_elem((ch, cw), 128.0);
        for cell in [16usize, 8, 4, 2] {
            let (nx, ny) = (cw / cell + 2, ch / cell + 2);
            let vals: Vec<f64> = (0..nx * ny).map(|_| rng.next() * 2.0 - 1.0).collect();
            for y in 0..ch {
                for x in 0..cw {
                    canvas[(y, x)] += 30.0 * vals[(y / cell) * nx + x / cell];
                }
            }
        }
        let (ox, oy) = ((M as f64 - dx) as usize, (M as f64 - dy) as usize);
        Array2::from_shape_fn((h, w), |(y, x)| {
            canvas[(y + oy, x + ox)].clamp(0.0, 255.0) as u8
        })
    }

    #[test]
    fn similarity_fit_recovers_a_rotation_and_ignores_the_outliers_flag() {
        // v(p) = t + σ (p − c) + ω (p − c)⊥ sampled at a 5×4 grid of block centres
        let (t, sc, om, c) = ([3.0, -2.0], 0.004, -0.02, [150.0, 110.0]);
        let (mut votes, mut pos) = (Vec::new(), Vec::new());
        for j in 0..4 {
            for i in 0..5 {
                let p = [24.0 + 64.0 * i as f64, 24.0 + 64.0 * j as f64];
                let (dx, dy) = (p[0] - c[0], p[1] - c[1]);
                votes.push([t[0] + sc * dx - om * dy, t[1] + sc * dy + om * dx]);
                pos.push(p);
            }
        }
        votes[7] = [40.0, 40.0]; // an outlier, flagged out
        let mut inl = vec![true; votes.len()];
        inl[7] = false;
        let f = Similarity::fit(&votes, &pos, &inl, votes.len() - 1);
        assert!((f.scale - sc).abs() < 1e-12 && (f.rotation - om).abs() < 1e-12);
        let m = f.at(c);
        assert!((m[0] - t[0]).abs() < 1e-9 && (m[1] - t[1]).abs() < 1e-9);
        // inliers bunched within one block: a translation only (their mean)
        let near: Vec<[f64; 2]> = (0..6).map(|i| [100.0 + i as f64, 100.0]).collect();
        let v: Vec<[f64; 2]> = (0..6).map(|i| [1.0 + 0.1 * i as f64, 0.0]).collect();
        let g = Similarity::fit(&v, &near, &[true; 6], 6);
        assert_eq!((g.scale, g.rotation), (0.0, 0.0));
        assert!((g.at([0.0, 0.0])[0] - 1.25).abs() < 1e-12);
    }

    #[test]
    fn finds_integer_shifts_of_every_size() {
        for &(dx, dy) in &[
            (0.0, 0.0),
            (3.0, -2.0),
            (-41.0, 17.0),
            (60.0, -58.0),
            (-8.0, 33.0),
        ] {
            let mut e = EgoMotion::new(EgoParams::default()).unwrap();
            let a = frame(640, 480, 0.0, 0.0);
            let b = frame(640, 480, dx, dy);
            assert!(!e.estimate(&GreyView::U8(a.view()), None).valid);
            let est = e.estimate(&GreyView::U8(b.view()), None);
            assert!(est.valid, "{dx},{dy}: {est:?}");
            assert!(
                (est.motion[0] - dx).abs() <= 1.0 && (est.motion[1] - dy).abs() <= 1.0,
                "{dx},{dy}: {est:?}"
            );
        }
    }

    #[test]
    fn ignores_a_moving_box_inside_the_exclusion() {
        let a = frame(640, 480, 0.0, 0.0);
        let mut b = frame(640, 480, 12.0, 5.0);
        // a patch in the middle moving otherwise (the object)
        let obj = frame(640, 480, -30.0, 20.0);
        for y in 120..360 {
            for x in 160..480 {
                b[(y, x)] = obj[(y, x)];
            }
        }
        let mut e = EgoMotion::new(EgoParams::default()).unwrap();
        e.estimate(&GreyView::U8(a.view()), Some([160.0, 120.0, 480.0, 360.0]));
        let est = e.estimate(&GreyView::U8(b.view()), Some([160.0, 120.0, 480.0, 360.0]));
        assert!(
            est.valid && (est.motion[0] - 12.0).abs() <= 1.0 && (est.motion[1] - 5.0).abs() <= 1.0,
            "{est:?}"
        );
    }

    #[test]
    fn no_estimate_on_a_flat_frame_or_a_size_change() {
        let flat = Array2::<u8>::from_elem((240, 320), 90);
        let mut e = EgoMotion::new(EgoParams::default()).unwrap();
        e.estimate(&GreyView::U8(flat.view()), None);
        let est = e.estimate(&GreyView::U8(flat.view()), None);
        assert!(!est.valid && est.motion == [0.0, 0.0] && est.n_blocks == 0);
        let other = frame(400, 300, 0.0, 0.0);
        assert!(!e.estimate(&GreyView::U8(other.view()), None).valid);
    }

    #[test]
    fn undo_takes_back_the_last_frame() {
        let (a, b, c) = (
            frame(320, 240, 0.0, 0.0),
            frame(320, 240, 5.0, 0.0),
            frame(320, 240, 9.0, 3.0),
        );
        let mut e = EgoMotion::new(EgoParams::default()).unwrap();
        e.estimate(&GreyView::U8(a.view()), None);
        e.estimate(&GreyView::U8(c.view()), None);
        e.undo();
        let with_undo = e.estimate(&GreyView::U8(b.view()), None);
        let mut f = EgoMotion::new(EgoParams::default()).unwrap();
        f.estimate(&GreyView::U8(a.view()), None);
        assert_eq!(with_undo, f.estimate(&GreyView::U8(b.view()), None));
        assert!(with_undo.valid);
        let mut g = EgoMotion::new(EgoParams::default()).unwrap();
        g.estimate(&GreyView::U8(a.view()), None);
        g.undo();
        assert!(g.prev.is_none());
    }

    #[test]
    fn v_fit_finds_the_minimum_of_a_v() {
        // samples of 2 |x − 0.3| + 0 at −1, 0, 1; mirrored; flat; a sample off the level
        assert!((v_fit(2.6, 0.6, 1.4) - 0.3).abs() < 1e-12);
        assert!((v_fit(1.4, 0.6, 2.6) + 0.3).abs() < 1e-12);
        assert_eq!(v_fit(1.0, 1.0, 1.0), 0.0);
        assert_eq!(v_fit(f64::INFINITY, 0.5, 1.0), 0.0);
    }

    #[test]
    fn bad_params_are_refused() {
        for p in [
            EgoParams {
                max_shift: f64::NAN,
                ..Default::default()
            },
            EgoParams {
                n_blocks: 0,
                ..Default::default()
            },
            EgoParams {
                inlier_px: 0.0,
                ..Default::default()
            },
            EgoParams {
                min_inliers: 40,
                ..Default::default()
            },
        ] {
            assert!(EgoMotion::new(p).is_err());
        }
    }
}
