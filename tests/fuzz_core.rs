//! Bounded fuzz of the Rust tracker core (`Tracker::step`) with proptest.
//!
//! Each case is a random configuration and a random stream: a procedural texture moved by
//! a random affine motion (small drifts, 50–150 px jumps, rotation, scale), with events
//! (blank frames, scene cuts, pure noise), corners from the texture (dropped out, jittered,
//! spurious ones added) or adversarial corner sets (none, one, duplicates, collinear,
//! random), ego-motion consistent, random or huge, uint8 or float32 frames of any scale.
//! After every step: no error, no panic, and the invariants below. Along the way: invalid
//! inputs are rejected with `InvalidInput` and leave the tracker bit-for-bit unchanged, and
//! a snapshot restored into a fresh tracker continues identically.
//!
//! Run: `cargo test --release --test fuzz_core` (`PROPTEST_CASES=2000` for a longer run).

use std::cell::Cell;

use ndarray::Array2;
use proptest::prelude::*;
use proptest::test_runner::{Config as ProptestConfig, TestCaseError, TestRunner};

use affinetrack::config::Config;
use affinetrack::error::TrackError;
use affinetrack::patch::GreyView;
use affinetrack::track::{FrameSummary, Mode, TrackState, Tracker, MAX_EGO_MOTION};

// ─── deterministic scene generation ──────────────────────────────────────────

fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Uniform in [0, 1) from three keys.
fn unit(a: u64, b: u64, c: u64) -> f64 {
    ((mix(a ^ mix(b ^ mix(c))) >> 11) as f64) / ((1u64 << 53) as f64)
}

/// Smooth value noise in [0, 1): lattice values every `cell` px, smoothstep blend.
fn value_noise(x: f64, y: f64, cell: f64, seed: u64) -> f64 {
    let (gx, gy) = (x / cell, y / cell);
    let (ix, iy) = (gx.floor(), gy.floor());
    let (fx, fy) = (gx - ix, gy - iy);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (ix, iy) = (ix as i64, iy as i64);
    let v = |dx: i64, dy: i64| unit((ix + dx) as u64, (iy + dy) as u64, seed);
    let top = v(0, 0) + sx * (v(1, 0) - v(0, 0));
    let bot = v(0, 1) + sx * (v(1, 1) - v(0, 1));
    top + sy * (bot - top)
}

fn texture(x: f64, y: f64, seed: u64) -> f64 {
    let v = 0.6 * value_noise(x, y, 9.0, seed) + 0.4 * value_noise(x, y, 4.0, seed ^ 0x55);
    255.0 * v
}

/// image = A world + t.
#[derive(Clone, Copy, Debug)]
struct Affine {
    a: [[f64; 2]; 2],
    t: [f64; 2],
}

impl Affine {
    const ID: Affine = Affine {
        a: [[1.0, 0.0], [0.0, 1.0]],
        t: [0.0, 0.0],
    };

    fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        [
            self.a[0][0] * p[0] + self.a[0][1] * p[1] + self.t[0],
            self.a[1][0] * p[0] + self.a[1][1] * p[1] + self.t[1],
        ]
    }

    fn inverse(&self, q: [f64; 2]) -> [f64; 2] {
        let det = self.a[0][0] * self.a[1][1] - self.a[0][1] * self.a[1][0];
        let (x, y) = (q[0] - self.t[0], q[1] - self.t[1]);
        [
            (self.a[1][1] * x - self.a[0][1] * y) / det,
            (-self.a[1][0] * x + self.a[0][0] * y) / det,
        ]
    }

    /// `m` after `self`: image ← m(image), m a rotation/scale about `c` then a shift.
    fn then(&self, m: &Motion, c: [f64; 2]) -> Affine {
        let (cs, sn) = (m.angle.cos() * m.scale, m.angle.sin() * m.scale);
        let r = [[cs, -sn], [sn, cs]];
        let mut a = [[0.0; 2]; 2];
        for (i, row) in a.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = r[i][0] * self.a[0][j] + r[i][1] * self.a[1][j];
            }
        }
        let tc = [self.t[0] - c[0], self.t[1] - c[1]];
        let t = [
            r[0][0] * tc[0] + r[0][1] * tc[1] + c[0] + m.shift[0],
            r[1][0] * tc[0] + r[1][1] * tc[1] + c[1] + m.shift[1],
        ];
        Affine { a, t }
    }
}

#[derive(Clone, Copy, Debug)]
struct Motion {
    shift: [f64; 2],
    angle: f64,
    scale: f64,
    /// Extra shift of the foreground layer (depth 1) over the background (depth 0): with
    /// it the corners span a rank-3 affine structure.
    parallax: [f64; 2],
}

#[derive(Clone, Copy, Debug)]
enum Event {
    Normal,
    Blank(u8),
    Cut,
    Noise,
}

#[derive(Clone, Copy, Debug)]
enum Corners {
    /// The world points' images: dropout probability, jitter (px), spurious count.
    World(f64, f64, usize),
    None,
    One,
    /// The same point repeated.
    Duplicates(usize),
    /// On a random line through the frame.
    Collinear(usize),
    /// Uniformly random.
    Random(usize),
    /// On the frame's edges and corners, exactly at the limits (−0.5, size − 0.5).
    Edges,
}

#[derive(Clone, Copy, Debug)]
enum Ego {
    Zero,
    /// −(the frame's shift): what a camera that moved would report.
    Consistent,
    Random([f64; 2]),
    Huge([f64; 2]),
}

#[derive(Clone, Copy, Debug)]
enum BadInput {
    NanCorner,
    OutsideCorner,
    WrongSize,
    NanPixel,
    NanEgo,
    HugeEgo,
}

impl BadInput {
    /// The frame itself is at fault (InvalidFrame), not the corners or ego-motion.
    fn is_frame(self) -> bool {
        matches!(self, BadInput::WrongSize | BadInput::NanPixel)
    }
}

#[derive(Clone, Debug)]
struct FrameSpec {
    motion: Motion,
    event: Event,
    corners: Corners,
    ego: Ego,
    bad: Option<BadInput>,
}

#[derive(Clone, Debug)]
struct Scenario {
    cfg: Config,
    w: usize,
    h: usize,
    seed: u64,
    n_points: usize,
    float_scale: Option<f32>,
    restore_at: usize,
    frames: Vec<FrameSpec>,
}

fn motion() -> impl Strategy<Value = Motion> {
    prop_oneof![
        24 => (-3.0f64..3.0, -3.0f64..3.0).prop_map(|(x, y)| Motion {
            shift: [x, y], angle: 0.0, scale: 1.0, parallax: [0.0, 0.0],
        }),
        6 => (-3.0f64..3.0, -3.0f64..3.0, -0.05f64..0.05, 0.97f64..1.03)
            .prop_map(|(x, y, a, s)| Motion { shift: [x, y], angle: a, scale: s, parallax: [0.0, 0.0] }),
        9 => (-2.0f64..2.0, -2.0f64..2.0, prop::array::uniform2(-1.5f64..1.5))
            .prop_map(|(x, y, p)| Motion { shift: [x, y], angle: 0.0, scale: 1.0, parallax: p }),
        1 => (50.0f64..150.0, any::<bool>(), any::<bool>()).prop_map(|(d, sx, sy)| Motion {
            shift: [if sx { d } else { -d }, if sy { d * 0.5 } else { -d * 0.5 }],
            angle: 0.0,
            scale: 1.0,
            parallax: [0.0, 0.0],
        }),
    ]
}

fn event() -> impl Strategy<Value = Event> {
    prop_oneof![
        60 => Just(Event::Normal),
        1 => any::<u8>().prop_map(Event::Blank),
        1 => Just(Event::Cut),
        1 => Just(Event::Noise),
    ]
}

fn corners() -> impl Strategy<Value = Corners> {
    prop_oneof![
        40 => (0.0f64..0.3, 0.0f64..0.5, 0usize..8).prop_map(|(d, j, s)| Corners::World(d, j, s)),
        1 => Just(Corners::None),
        1 => Just(Corners::One),
        1 => (2usize..12).prop_map(Corners::Duplicates),
        1 => (2usize..20).prop_map(Corners::Collinear),
        1 => (1usize..400).prop_map(Corners::Random),
        1 => Just(Corners::Edges),
    ]
}

fn ego() -> impl Strategy<Value = Ego> {
    prop_oneof![
        6 => Just(Ego::Zero),
        2 => Just(Ego::Consistent),
        1 => prop::array::uniform2(-300.0f64..300.0).prop_map(Ego::Random),
        1 => prop::array::uniform2(-MAX_EGO_MOTION..=MAX_EGO_MOTION).prop_map(Ego::Huge),
    ]
}

fn bad_input() -> impl Strategy<Value = Option<BadInput>> {
    prop_oneof![
        30 => Just(None),
        1 => prop_oneof![
            Just(BadInput::NanCorner),
            Just(BadInput::OutsideCorner),
            Just(BadInput::WrongSize),
            Just(BadInput::NanPixel),
            Just(BadInput::NanEgo),
            Just(BadInput::HugeEgo),
        ]
        .prop_map(Some),
    ]
}

fn frame_spec() -> impl Strategy<Value = FrameSpec> {
    (motion(), event(), corners(), ego(), bad_input()).prop_map(
        |(motion, event, corners, ego, bad)| FrameSpec {
            motion,
            event,
            corners,
            ego,
            bad,
        },
    )
}

/// Log-uniform in [lo, hi].
fn log_range(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
    (lo.ln()..=hi.ln()).prop_map(f64::exp)
}

/// Anywhere in the ranges `Config::validate` (and TrackerConfig) accept.
fn wide_config() -> impl Strategy<Value = Config> {
    let a = (
        prop_oneof![Just(3usize), Just(9), Just(15), Just(31)],
        prop_oneof![log_range(1e-3, 0.999), Just(0.999_999)],
        log_range(1e-2, 50.0),
        log_range(1e-2, 100.0),
        log_range(1e-3, 1e6),
        log_range(1e-3, 1e4),
        log_range(1e-3, 1e4),
        prop_oneof![0u32..3, Just(10_000)],
        prop_oneof![0u32..3, Just(10_000)],
    );
    let b = (
        prop_oneof![2usize..4, Just(100)],
        4usize..6,
        0usize..3,
        4usize..6,
        prop_oneof![Just(1.0), log_range(1.0, 1e6)],
        log_range(1e-3, 1e4),
        log_range(1e-3, 1e6),
        log_range(1e-3, 1e4),
        any::<bool>(),
    );
    (a, b).prop_map(|(a, b)| assemble(a, b))
}

fn config() -> impl Strategy<Value = Config> {
    prop_oneof![4 => tracking_config(), 1 => wide_config()]
}

/// The part of the ranges where tracking works: most cases reach AFFINE mode.
fn tracking_config() -> impl Strategy<Value = Config> {
    let a = (
        prop_oneof![Just(3usize), Just(5), Just(7), Just(9), Just(11)],
        0.3f64..1.0,
        0.2f64..4.0,
        0.1f64..5.0,
        1.0f64..30.0,
        1.0f64..30.0,
        1.0f64..40.0,
        0u32..8,
        0u32..30,
    );
    let b = (
        2usize..9,
        4usize..14,
        0usize..40,
        4usize..14,
        1.0f64..10.0,
        0.1f64..5.0,
        1.0f64..30.0,
        1.0f64..40.0,
        any::<bool>(),
    );
    (a, b).prop_map(|(a, b)| assemble(a, b))
}

fn scenario() -> impl Strategy<Value = Scenario> {
    (
        config(),
        prop_oneof![4 => 13usize..80, 1 => 80usize..200],
        prop_oneof![4 => 13usize..64, 1 => 64usize..160],
        any::<u64>(),
        prop_oneof![1 => 0usize..8, 6 => 8usize..80],
        prop_oneof![
            3 => Just(None),
            1 => prop_oneof![
                Just(1.0f32 / 255.0),
                Just(1.0),
                Just(-3.0),
                Just(1e6),
                Just(1e30),
                Just(-1e30),
                Just(1e-38),
            ]
            .prop_map(Some),
        ],
        0usize..60,
        prop::collection::vec(frame_spec(), 1..60),
    )
        .prop_map(
            |(cfg, w, h, seed, n_points, float_scale, restore_at, frames)| Scenario {
                w: w.max(cfg.patch_size + 2),
                h: h.max(cfg.patch_size + 2),
                cfg,
                seed,
                n_points,
                float_scale,
                restore_at,
                frames,
            },
        )
}

/// A rendered frame: the grey image (u8 or f32), its corners and the ego-motion.
struct Rendered {
    u8_img: Array2<u8>,
    f32_img: Array2<f32>,
    corners: Vec<[f64; 2]>,
    ego: [f64; 2],
}

impl Rendered {
    fn view(&self, float: bool) -> GreyView<'_> {
        if float {
            GreyView::F32(self.f32_img.view())
        } else {
            GreyView::U8(self.u8_img.view())
        }
    }
}

/// Expands a scenario into frames, deterministically.
struct Stream {
    pose: Affine,
    /// Image offset of the foreground layer (a rectangle of world points) over the
    /// background: the accumulated parallax.
    fg_offset: [f64; 2],
    fg_rect: [f64; 4],
    tex_seed: u64,
    world: Vec<[f64; 2]>,
}

impl Stream {
    fn new(sc: &Scenario) -> Stream {
        let world = (0..sc.n_points)
            .map(|i| {
                [
                    unit(sc.seed, i as u64, 1) * (sc.w as f64 - 1.0),
                    unit(sc.seed, i as u64, 2) * (sc.h as f64 - 1.0),
                ]
            })
            .collect();
        let (w, h) = (sc.w as f64, sc.h as f64);
        Stream {
            pose: Affine::ID,
            fg_offset: [0.0, 0.0],
            fg_rect: [0.25 * w, 0.25 * h, 0.75 * w, 0.75 * h],
            tex_seed: sc.seed,
            world,
        }
    }

    fn in_fg(&self, p: [f64; 2]) -> bool {
        let r = &self.fg_rect;
        p[0] >= r[0] && p[0] <= r[2] && p[1] >= r[1] && p[1] <= r[3]
    }

    /// The world point seen at image point q, and whether it is on the foreground.
    fn seen_at(&self, q: [f64; 2]) -> ([f64; 2], bool) {
        let fg = self
            .pose
            .inverse([q[0] - self.fg_offset[0], q[1] - self.fg_offset[1]]);
        if self.in_fg(fg) {
            (fg, true)
        } else {
            (self.pose.inverse(q), false)
        }
    }

    /// Image of world point p, None when the foreground hides it.
    fn image_of(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        let q = self.pose.apply(p);
        if self.in_fg(p) {
            return Some([q[0] + self.fg_offset[0], q[1] + self.fg_offset[1]]);
        }
        (!self.seen_at(q).1).then_some(q)
    }

    fn render(&mut self, sc: &Scenario, k: usize, f: &FrameSpec) -> Rendered {
        let (w, h) = (sc.w, sc.h);
        let key = sc.seed ^ (k as u64).wrapping_mul(0x1000_0001);
        if k > 0 {
            let c = [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0];
            self.pose = self.pose.then(&f.motion, c);
            self.fg_offset[0] += f.motion.parallax[0];
            self.fg_offset[1] += f.motion.parallax[1];
        }
        if let Event::Cut = f.event {
            self.tex_seed = mix(self.tex_seed);
        }
        let img = Array2::from_shape_fn((h, w), |(y, x)| match f.event {
            Event::Blank(v) => v as f64,
            Event::Noise => 255.0 * unit(key, (y * w + x) as u64, 3),
            Event::Normal | Event::Cut => {
                let (p, fg) = self.seen_at([x as f64, y as f64]);
                texture(p[0] + 1000.0, p[1] + 1000.0, self.tex_seed ^ u64::from(fg))
            }
        });
        let u8_img = img.mapv(|v| v.round().clamp(0.0, 255.0) as u8);
        let scale = sc.float_scale.unwrap_or(1.0);
        let f32_img = img.mapv(|v| v as f32 * scale);
        let inside = |p: &[f64; 2]| {
            p[0] >= -0.5 && p[0] <= w as f64 - 0.5 && p[1] >= -0.5 && p[1] <= h as f64 - 0.5
        };
        let rand_pt = |i: u64, salt: u64| {
            [
                unit(key, i, salt) * (w as f64 - 1.0),
                unit(key, i, salt + 1) * (h as f64 - 1.0),
            ]
        };
        let mut corners: Vec<[f64; 2]> = match f.corners {
            Corners::World(drop, jitter, spurious) => {
                let mut cs = Vec::new();
                for (i, wp) in self.world.iter().enumerate() {
                    if unit(key, i as u64, 10) < drop {
                        continue;
                    }
                    let Some(p) = self.image_of(*wp) else {
                        continue;
                    };
                    let j = [
                        jitter * (2.0 * unit(key, i as u64, 11) - 1.0),
                        jitter * (2.0 * unit(key, i as u64, 12) - 1.0),
                    ];
                    cs.push([p[0] + j[0], p[1] + j[1]]);
                }
                for s in 0..spurious {
                    let at = (unit(key, s as u64, 13) * (cs.len() + 1) as f64) as usize;
                    cs.insert(at.min(cs.len()), rand_pt(s as u64, 14));
                }
                cs
            }
            Corners::None => Vec::new(),
            Corners::One => vec![rand_pt(0, 20)],
            Corners::Duplicates(n) => vec![rand_pt(0, 22); n],
            Corners::Collinear(n) => {
                let (a, b) = (rand_pt(0, 24), rand_pt(1, 24));
                (0..n)
                    .map(|i| {
                        let t = i as f64 / (n - 1).max(1) as f64;
                        [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]
                    })
                    .collect()
            }
            Corners::Random(n) => (0..n as u64).map(|i| rand_pt(i, 26)).collect(),
            Corners::Edges => {
                let (x1, y1) = (w as f64 - 0.5, h as f64 - 0.5);
                let mid = [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0];
                vec![
                    [-0.5, -0.5],
                    [x1, -0.5],
                    [-0.5, y1],
                    [x1, y1],
                    [mid[0], -0.5],
                    [-0.5, mid[1]],
                    [x1, mid[1]],
                    [mid[0], y1],
                ]
            }
        };
        corners.retain(inside);
        let ego = match f.ego {
            Ego::Zero => [0.0, 0.0],
            Ego::Consistent => [-f.motion.shift[0], -f.motion.shift[1]],
            Ego::Random(u) | Ego::Huge(u) => u,
        };
        Rendered {
            u8_img,
            f32_img,
            corners,
            ego,
        }
    }
}

// ─── coverage: what the fuzzing reached ──────────────────────────────────────

/// Per-thread counters (each #[test] runs on its own thread).
#[derive(Default)]
struct Reached {
    frames: Cell<usize>,
    affine: Cell<usize>,
    rank2: Cell<usize>,
    rank3: Cell<usize>,
    forced: Cell<usize>,
    rejected: Cell<usize>,
    fallbacks: Cell<usize>,
    bad_probes: Cell<usize>,
    restored: Cell<usize>,
}

thread_local! {
    static REACHED: Reached = Reached::default();
}

fn bump(c: &Cell<usize>, by: usize) {
    c.set(c.get() + by);
}

fn tally(s: &FrameSummary, was_affine: bool, now_affine: bool) {
    REACHED.with(|r| {
        bump(&r.frames, 1);
        if s.h_valid && (was_affine || now_affine) {
            bump(&r.affine, 1);
            bump(if s.rank == 2 { &r.rank2 } else { &r.rank3 }, 1);
        }
        bump(&r.forced, s.n_forced);
        bump(&r.rejected, s.n_rejected);
        if was_affine && !now_affine {
            bump(&r.fallbacks, 1);
        }
    });
}

// ─── invariants ──────────────────────────────────────────────────────────────

fn check_invariants(t: &Tracker, s: &FrameSummary, m: usize, bound: usize) -> Result<(), String> {
    let st = &t.state.store;
    let n = st.len();
    // every column in step with the ids (the store's own check, table-generated)
    if let Err(e) = st.check_lengths(t.state.dims()) {
        return Err(format!("store columns out of step: n = {n}: {e}"));
    }
    if st.id.windows(2).any(|w| w[0] >= w[1])
        || st.id.iter().any(|&i| i < 0 || i >= t.state.next_id)
    {
        return Err(format!(
            "ids not strictly increasing in [0, next_id): {:?}",
            st.id
        ));
    }
    let count = |code: TrackState| st.state.iter().filter(|&&c| c == code).count();
    if s.n_tracks != n
        || s.n_matched != count(TrackState::Matched)
        || s.n_predicted != count(TrackState::Predicted)
        || s.n_new != count(TrackState::New)
        || s.n_forced != count(TrackState::Forced)
        || s.n_detected != m
    {
        return Err(format!("counts do not match the states: {s:?}"));
    }
    // the searched matches (search.rs) observe a track without a detected corner
    if s.n_matched + s.n_forced + s.n_new > m + s.n_searched {
        return Err(format!(
            "more observations than corners ({m}) plus searched matches: {s:?}"
        ));
    }
    if n > bound {
        return Err(format!("{n} tracks exceed the bound {bound}"));
    }
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    for i in 0..n {
        if !(finite(&st.out[i]) && finite(&st.pos[i]) && finite(st.x[i].as_slice())) {
            return Err(format!("track {} has a non-finite position", st.id[i]));
        }
        if !finite(st.p[i].as_slice()) || !finite(st.s_cov[i].as_slice()) {
            return Err(format!("track {} has a non-finite covariance", st.id[i]));
        }
        if st.has_filter[i] && (st.p[i][(0, 0)] <= 0.0 || st.p[i][(1, 1)] <= 0.0) {
            return Err(format!("track {} lost its position variance", st.id[i]));
        }
    }
    if !(finite(&s.gaze) && finite(&s.com) && s.h.iter().all(|r| finite(r))) {
        return Err(format!("non-finite gaze / com / h: {s:?}"));
    }
    if !(s.rms_error.is_nan() || s.rms_error >= 0.0) || s.gaze_speed.is_nan() || s.gaze_speed < 0.0
    {
        return Err(format!("bad rms_error / gaze_speed: {s:?}"));
    }
    if !(s.rank == 2 || s.rank == 3) {
        return Err(format!("bad mode / rank: {s:?}"));
    }
    Ok(())
}

/// A bad call; it must fail with InvalidFrame (a bad frame) or InvalidInput (bad corners
/// or ego-motion) and change nothing.
fn probe_bad_input(
    t: &mut Tracker,
    bad: BadInput,
    r: &Rendered,
    float: bool,
) -> Result<(), String> {
    let before = format!("{:?}", t.snapshot());
    let mut corners = r.corners.clone();
    let mut ego = r.ego;
    let (h, w) = r.u8_img.dim();
    let wrong = Array2::<u8>::zeros((h + 1, w));
    let mut nan_img = r.f32_img.clone();
    let result = match bad {
        BadInput::NanCorner => {
            corners.push([f64::NAN, 1.0]);
            t.step(&r.view(float), &corners, ego)
        }
        BadInput::OutsideCorner => {
            corners.insert(0, [w as f64 + 3.0, 0.0]);
            t.step(&r.view(float), &corners, ego)
        }
        BadInput::WrongSize => {
            if t.state.frame_dim.is_none() {
                return Ok(()); // any size is fine before the first frame
            }
            t.step(&GreyView::U8(wrong.view()), &corners, ego)
        }
        BadInput::NanPixel => {
            nan_img[(h / 2, w / 2)] = f32::NAN;
            t.step(&GreyView::F32(nan_img.view()), &corners, ego)
        }
        BadInput::NanEgo => {
            ego[1] = f64::NAN;
            t.step(&r.view(float), &corners, ego)
        }
        BadInput::HugeEgo => {
            ego[0] = 2.0 * MAX_EGO_MOTION;
            t.step(&r.view(float), &corners, ego)
        }
    };
    REACHED.with(|c| bump(&c.bad_probes, 1));
    match result {
        Err(TrackError::InvalidInput(_)) if !bad.is_frame() => {}
        Err(TrackError::InvalidFrame(_)) if bad.is_frame() => {}
        other => return Err(format!("{bad:?} was not rejected: {other:?}")),
    }
    if format!("{:?}", t.snapshot()) != before {
        return Err(format!("{bad:?} changed the tracker's state"));
    }
    Ok(())
}

fn run_scenario(sc: &Scenario) -> Result<(), String> {
    let mut t = Tracker::new(sc.cfg.clone()).map_err(|e| format!("config rejected: {e}"))?;
    let mut restored: Option<Tracker> = None;
    let mut stream = Stream::new(sc);
    let float = sc.float_scale.is_some();
    let lifetime = sc.cfg.max_missed.max(sc.cfg.max_missed_structured) as usize + 1;
    let mut recent: Vec<usize> = Vec::new();
    for (k, spec) in sc.frames.iter().enumerate() {
        let r = stream.render(sc, k, spec);
        if let Some(bad) = spec.bad {
            probe_bad_input(&mut t, bad, &r, float).map_err(|e| format!("frame {k}: {e}"))?;
        }
        if k == sc.restore_at {
            restored = Some(
                Tracker::from_snapshot(t.snapshot())
                    .map_err(|e| format!("frame {k}: snapshot not restorable: {e}"))?,
            );
        }
        let view = r.view(float);
        let was_affine = t.state.mode == Mode::Affine;
        let s = t
            .step(&view, &r.corners, r.ego)
            .map_err(|e| format!("frame {k}: step failed: {e}"))?;
        recent.push(r.corners.len());
        // every track was born from a corner of its last `lifetime` frames; the direct
        // search (search.rs) keeps a track alive without a corner, so with it on only
        // the corners of every frame so far bound the store (a search never spawns)
        let start = if sc.cfg.search_radius > 0 {
            0
        } else {
            recent.len().saturating_sub(lifetime)
        };
        let bound: usize = recent[start..].iter().sum();
        check_invariants(&t, &s, r.corners.len(), bound).map_err(|e| format!("frame {k}: {e}"))?;
        tally(&s, was_affine, t.state.mode == Mode::Affine);
        if let Some(b) = restored.as_mut() {
            let s2 = b
                .step(&view, &r.corners, r.ego)
                .map_err(|e| format!("frame {k}: restored step failed: {e}"))?;
            if format!("{s:?}") != format!("{s2:?}")
                || format!("{:?}", t.snapshot()) != format!("{:?}", b.snapshot())
            {
                return Err(format!("frame {k}: the restored tracker diverged"));
            }
            REACHED.with(|c| bump(&c.restored, 1));
        }
    }
    Ok(())
}

fn cases() -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300)
}

/// The fuzz: `cases()` random scenarios (shrunk to a minimal one on failure), then what
/// they reached, which must include rank-2 and rank-3 bases, forced and rejected matches,
/// fallbacks to KALMAN, rejected bad inputs and restored trackers.
#[test]
fn step_never_fails_on_valid_input() {
    let mut runner = TestRunner::new(ProptestConfig {
        cases: cases(),
        failure_persistence: None,
        max_shrink_iters: 2000,
        ..ProptestConfig::default()
    });
    let outcome = runner.run(&scenario(), |sc| {
        run_scenario(&sc).map_err(TestCaseError::fail)
    });
    if let Err(e) = outcome {
        panic!("{e}");
    }
    let reached = REACHED.with(|r| {
        [
            ("frames", r.frames.get()),
            ("frames with a basis", r.affine.get()),
            ("rank-2 bases", r.rank2.get()),
            ("rank-3 bases", r.rank3.get()),
            ("forced matches", r.forced.get()),
            ("rejected matches", r.rejected.get()),
            ("fallbacks to kalman", r.fallbacks.get()),
            ("bad inputs rejected", r.bad_probes.get()),
            ("frames checked after restore", r.restored.get()),
        ]
    });
    println!("fuzz_core: {} cases; {reached:?}", cases());
    for (what, n) in reached {
        assert!(n > 0, "the fuzz never reached: {what}");
    }
}

/// A fixed long stream (no proptest): 2 000 frames of drifting texture with occasional
/// cuts; the store stays within its bound and every invariant holds throughout.
#[test]
fn long_stream_stays_bounded() {
    let sc = Scenario {
        cfg: Config::default(),
        w: 64,
        h: 48,
        seed: 7,
        n_points: 40,
        float_scale: None,
        restore_at: usize::MAX,
        frames: (0..2000)
            .map(|k| FrameSpec {
                motion: Motion {
                    shift: [((k as f64) * 0.1).sin(), ((k as f64) * 0.07).cos() * 0.5],
                    angle: 0.0,
                    scale: 1.0,
                    parallax: [0.3 * ((k as f64) * 0.13).sin(), 0.0],
                },
                event: if k % 500 == 499 {
                    Event::Cut
                } else {
                    Event::Normal
                },
                corners: Corners::World(0.05, 0.2, 2),
                ego: Ego::Zero,
                bad: None,
            })
            .collect(),
    };
    run_scenario(&sc).unwrap_or_else(|e| panic!("{e}"));
}

/// The Config a strategy's two tuples describe (basis_corners = min_affine_corners + extra).
type ConfigA = (usize, f64, f64, f64, f64, f64, f64, u32, u32);
type ConfigB = (usize, usize, usize, usize, f64, f64, f64, f64, bool);
fn assemble(a: ConfigA, b: ConfigB) -> Config {
    Config {
        patch_size: a.0,
        min_correlation: a.1,
        measurement_sigma: a.2,
        process_noise: a.3,
        gate_chi2: a.4,
        init_search_radius: a.5,
        max_search_radius: a.6,
        max_missed: a.7,
        max_missed_structured: a.8,
        history_frames: b.0,
        min_affine_corners: b.1,
        basis_corners: b.1 + b.2,
        min_basis_corners: b.3,
        degenerate_ratio: b.4,
        max_affine_residual: b.5,
        structure_gate_chi2: b.6,
        max_force_radius: b.7,
        apply_structure: b.8,
        ..Config::default()
    }
}
