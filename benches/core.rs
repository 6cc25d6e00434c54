//! Criterion benches of the core pieces, one `criterion_group!` per area so that
//! further areas (the tracker) add a group and an entry in `criterion_main!`.
//!
//! Run: `cargo bench --bench core` (add a filter, e.g. `-- kalman`, `-- tracker`).
//! After the criterion groups, `main` prints the 25 Hz budget table of the whole
//! `Tracker::step` (see the tracker section and docs/benchmarks.md).

use std::hint::black_box;

use criterion::{criterion_group, BatchSize, Criterion, Throughput};
use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use ndarray::Array2;

use affinetrack::factor::factorize;
use affinetrack::grid::Grid;
use affinetrack::kalman;
use affinetrack::lstsq::{fit_basis, solve_structure, BasisSolver};
use affinetrack::patch::{extract_normalised, ncc, GreyView};

/// Deterministic uniform numbers in [−1, 1).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64) / ((1u64 << 53) as f64) * 2.0 - 1.0
    }
}

const CORNERS: usize = 300;

// ─── kalman ──────────────────────────────────────────────────────────────────

fn bench_kalman(c: &mut Criterion) {
    let mut rng = Lcg(1);
    let q = kalman::process_noise(1.0);
    let r = 4.0;
    let states: Vec<(Vector4<f64>, Matrix4<f64>)> = (0..CORNERS)
        .map(|_| {
            let z0 = [rng.next() * 300.0 + 320.0, rng.next() * 200.0 + 240.0];
            let z1 = [z0[0] + rng.next() * 3.0, z0[1] + rng.next() * 3.0];
            kalman::init_from_two(z0, z1, [0.0, 0.0], r)
        })
        .collect();
    let zs: Vec<[f64; 2]> = states
        .iter()
        .map(|(x, _)| [x[0] + x[2] + rng.next(), x[1] + x[3] + rng.next()])
        .collect();
    let mut g = c.benchmark_group("kalman");
    g.throughput(Throughput::Elements(CORNERS as u64));
    g.bench_function("predict_update_x300", |b| {
        b.iter_batched_ref(
            || states.clone(),
            |st| {
                for ((x, p), z) in st.iter_mut().zip(&zs) {
                    kalman::predict(x, p, black_box(&q), black_box([0.5, -0.5]));
                    let _ = black_box(kalman::update(x, p, black_box(*z), r));
                }
            },
            BatchSize::SmallInput,
        )
    });
    g.bench_function("mahalanobis2_x300", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for ((x, p), z) in states.iter().zip(&zs) {
                acc += affinetrack::track::gate::mahalanobis2(black_box(p), r, black_box(x), *z)
                    .unwrap_or(0.0);
            }
            black_box(acc)
        })
    });
    g.finish();
}

// ─── patch ───────────────────────────────────────────────────────────────────

fn bench_patch(c: &mut Criterion) {
    let mut rng = Lcg(2);
    let img = Array2::from_shape_fn((480, 640), |_| ((rng.next() + 1.0) * 127.5) as u8);
    let view = GreyView::U8(img.view());
    let half = 4;
    let side2 = 81;
    let pts: Vec<[f64; 2]> = (0..CORNERS)
        .map(|_| [rng.next() * 300.0 + 320.0, rng.next() * 220.0 + 240.0])
        .collect();
    let mut a = vec![0.0; CORNERS * side2];
    let mut b = vec![0.0; CORNERS * side2];
    for (k, p) in pts.iter().enumerate() {
        let (sa, sb) = (k * side2, (k + 1) * side2);
        extract_normalised(&view, p[0], p[1], half, &mut a[sa..sb]);
        extract_normalised(&view, p[0] + 1.0, p[1] - 1.0, half, &mut b[sa..sb]);
    }
    let mut g = c.benchmark_group("patch");
    g.throughput(Throughput::Elements(CORNERS as u64));
    g.bench_function("ncc_9x9_x300", |bch| {
        bch.iter(|| {
            let mut acc = 0.0;
            for (pa, pb) in black_box(&a)
                .chunks_exact(side2)
                .zip(black_box(&b).chunks_exact(side2))
            {
                acc += ncc(pa, pb);
            }
            black_box(acc)
        })
    });
    let mut out = vec![0.0; CORNERS * side2];
    g.bench_function("extract_9x9_u8_x300", |bch| {
        bch.iter(|| {
            for (p, o) in pts.iter().zip(out.chunks_exact_mut(side2)) {
                black_box(extract_normalised(black_box(&view), p[0], p[1], half, o));
            }
        })
    });
    g.finish();
}

// ─── grid ────────────────────────────────────────────────────────────────────

fn bench_grid(c: &mut Criterion) {
    let mut rng = Lcg(3);
    let xs: Vec<f64> = (0..CORNERS).map(|_| (rng.next() + 1.0) * 320.0).collect();
    let ys: Vec<f64> = (0..CORNERS).map(|_| (rng.next() + 1.0) * 240.0).collect();
    let mut grid = Grid::new();
    grid.rebuild(&xs, &ys, 16.0);
    let mut g = c.benchmark_group("grid");
    g.throughput(Throughput::Elements(CORNERS as u64));
    g.bench_function("rebuild_x300", |b| {
        b.iter(|| grid.rebuild(black_box(&xs), black_box(&ys), black_box(16.0)))
    });
    g.bench_function("query_box_16px_x300", |b| {
        b.iter(|| {
            let mut n = 0usize;
            for (&x, &y) in xs.iter().zip(&ys) {
                grid.for_each_in_box(x - 8.0, y - 8.0, x + 8.0, y + 8.0, |i| n += i & 1);
            }
            black_box(n)
        })
    });
    g.finish();
}

// ─── factor ──────────────────────────────────────────────────────────────────

fn bench_factor(c: &mut Criterion) {
    let mut rng = Lcg(4);
    let (frames, pts) = (5usize, 50usize);
    let x: Vec<[f64; 3]> = (0..pts)
        .map(|_| [rng.next() * 40.0, rng.next() * 40.0, rng.next() * 40.0])
        .collect();
    let mut w = vec![0.0; 2 * frames * pts];
    for f in 0..frames {
        let a: Vec<f64> = (0..6).map(|_| rng.next() * 2.0).collect();
        for (j, p) in x.iter().enumerate() {
            for r in 0..2 {
                w[(2 * f + r) * pts + j] = a[3 * r] * p[0]
                    + a[3 * r + 1] * p[1]
                    + a[3 * r + 2] * p[2]
                    + 300.0
                    + 0.1 * rng.next();
            }
        }
    }
    let mut g = c.benchmark_group("factor");
    // the tracker's degenerate_ratio (a ratio below 1 is refused before any work is done)
    g.bench_function("factorize_10x50", |b| {
        b.iter(|| factorize(black_box(&w), 2 * frames, pts, black_box(2.0)))
    });
    // the initialisation's consensus search on the same matrix: hypothesis 0 (the one
    // factorisation above) and the 280 four-corner hypotheses
    let cfg = affinetrack::config::Config::default();
    g.bench_function("init_consensus_10x50", |b| {
        b.iter(|| affinetrack::track::init::consensus_of(black_box(&w), 2 * frames, pts, &cfg, 2.0))
    });
    g.finish();
}

// ─── lstsq ───────────────────────────────────────────────────────────────────

fn bench_lstsq(c: &mut Criterion) {
    let mut rng = Lcg(5);
    let n = 50;
    let h = [[30.0, -4.0, 12.0, 320.0], [5.0, 25.0, -8.0, 240.0]];
    let s: Vec<[f64; 3]> = (0..n)
        .map(|_| [rng.next() * 2.0, rng.next() * 2.0, rng.next() * 2.0])
        .collect();
    let xy: Vec<[f64; 2]> = s
        .iter()
        .map(|si| {
            let p = affinetrack::lstsq::predict(&h, *si);
            [p[0] + 0.3 * rng.next(), p[1] + 0.3 * rng.next()]
        })
        .collect();
    let mut solver = BasisSolver::with_capacity(n);
    let info = Matrix3::new(4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0);
    let vec = Vector3::new(1.0, -2.0, 0.5);
    let mut g = c.benchmark_group("lstsq");
    g.bench_function("fit_basis_n50", |b| {
        b.iter(|| fit_basis(black_box(&s), black_box(&xy), 3))
    });
    g.bench_function("basis_solver_n50", |b| {
        b.iter(|| solver.fit(black_box(&s), black_box(&xy), 3))
    });
    g.bench_function("solve_structure", |b| {
        b.iter(|| solve_structure(black_box(&info), black_box(&vec), 3))
    });
    g.finish();
}

// ─── tracker ─────────────────────────────────────────────────────────────────
//
// The whole per-frame `Tracker::step` on a synthetic scene rendered in Rust (no Python):
// a procedural texture (value noise at three scales plus a faint checker) is warped by a
// small similarity transform (translation ±8/±5 px, rotation ±0.4°, scale ±0.4 % about
// the image centre) that moves smoothly along a closed cycle of `CYCLE` frames and comes
// back, so the tracker can be stepped for ever. The n "corners" are points of the texture
// on a jittered grid, mapped through the same transform (so they move with the texture)
// plus 0.25 px position noise; per frame 4 % of them are missing (as Harris drops corners)
// and 4 % spurious corners are added at random places. Frame size grows with n so the
// density stays near one corner per 25–35 px: 640×480 (n ≤ 300), 1280×960 (1000),
// 1920×1080 (3000). The world is planar, so the factorisation finds rank 2 (the same code
// path as rank 3).
//
// One criterion iteration = one `step` on the next frame of the cycle (the tracker is
// not Clone, so it is stepped on: a sample averages over consecutive cycle phases; the
// store size and mode are stationary after warm-up). Variants:
//   kalman_pure    min_affine_corners = basis_corners = huge: never initialises, pure
//                  Reid–Murray matching (plus the per-frame initialisation check);
//   kalman_shadow  apply_structure = false ("kalman" method): the affine machinery runs
//                  in shadow (basis fits, outlier tests, structure), nothing is applied;
//   affine         the default config, AFFINE mode: Kalman matching + basis + rejection +
//                  forced matches + structure.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;
use std::time::{Duration, Instant, SystemTime};

use criterion::BenchmarkId;

use affinetrack::config::Config;
use affinetrack::track::{FrameSummary, Mode, Tracker};

/// Nominal corner counts.
const SIZES: [usize; 4] = [100, 300, 1000, 3000];
/// Frames of the closed motion cycle (pre-rendered).
const CYCLE: usize = 24;
/// Frames stepped before a tracker is benchmarked (AFFINE mode starts after
/// `history_frames` + 1 of them).
const WARMUP_FRAMES: usize = 12;
/// Per-frame probability that a corner is not detected / fraction of spurious corners.
const DROPOUT: f64 = 0.04;
const SPURIOUS: f64 = 0.04;
/// The 25 Hz frame budget.
const BUDGET: Duration = Duration::from_millis(40);

fn frame_size(n: usize) -> (usize, usize) {
    match n {
        0..=300 => (640, 480),
        301..=1000 => (1280, 960),
        _ => (1920, 1080),
    }
}

/// splitmix64 finaliser.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Deterministic uniform number in [0, 1) from three keys.
fn unit(a: u64, b: u64, c: u64) -> f64 {
    let h = mix(a ^ mix(b ^ mix(c)));
    ((h >> 11) as f64) / ((1u64 << 53) as f64)
}

/// Smooth value noise in [0, 1): random lattice values every `cell` px, smoothstep blend.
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

/// World corners: jittered grid inside a 24 px margin, in a random order (Harris returns
/// corners strongest first, i.e. spatially scattered).
fn world_corners(n: usize, w: usize, h: usize) -> Vec<[f64; 2]> {
    let margin = 24.0;
    let (ww, wh) = (w as f64 - 2.0 * margin, h as f64 - 2.0 * margin);
    let spacing = (ww * wh / n as f64).sqrt();
    let cols = (ww / spacing).ceil().max(1.0) as usize;
    let rows = n.div_ceil(cols).max((wh / spacing).ceil() as usize);
    let (cw, ch) = (ww / cols as f64, wh / rows as f64);
    let mut cells: Vec<usize> = (0..cols * rows).collect();
    let mut rng = Lcg(0xC0FFEE ^ n as u64);
    for i in (1..cells.len()).rev() {
        let j = (((rng.next() + 1.0) / 2.0) * (i + 1) as f64) as usize;
        cells.swap(i, j.min(i));
    }
    cells.truncate(n);
    cells
        .iter()
        .map(|&c| {
            let (cx, cy) = ((c % cols) as f64 + 0.5, (c / cols) as f64 + 0.5);
            [
                margin + (cx + 0.35 * rng.next()) * cw,
                margin + (cy + 0.35 * rng.next()) * ch,
            ]
        })
        .collect()
}

/// The similarity transform of frame k (image = c + s R(θ) (world − c) + t).
#[derive(Clone, Copy)]
struct Warp {
    c: [f64; 2],
    t: [f64; 2],
    cos: f64,
    sin: f64,
    s: f64,
}

impl Warp {
    fn of_frame(k: usize, w: usize, h: usize) -> Warp {
        let ph = 2.0 * std::f64::consts::PI * (k % CYCLE) as f64 / CYCLE as f64;
        let theta = (0.4f64).to_radians() * (ph + 0.7).sin();
        Warp {
            c: [(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0],
            t: [8.0 * ph.sin(), 5.0 * (ph + 1.3).sin()],
            cos: theta.cos(),
            sin: theta.sin(),
            s: 1.0 + 0.004 * (ph + 2.1).sin(),
        }
    }

    fn forward(&self, p: [f64; 2]) -> [f64; 2] {
        let (dx, dy) = (p[0] - self.c[0], p[1] - self.c[1]);
        [
            self.c[0] + self.s * (self.cos * dx - self.sin * dy) + self.t[0],
            self.c[1] + self.s * (self.sin * dx + self.cos * dy) + self.t[1],
        ]
    }

    fn inverse(&self, p: [f64; 2]) -> [f64; 2] {
        let (dx, dy) = (
            (p[0] - self.c[0] - self.t[0]) / self.s,
            (p[1] - self.c[1] - self.t[1]) / self.s,
        );
        [
            self.c[0] + self.cos * dx + self.sin * dy,
            self.c[1] - self.sin * dx + self.cos * dy,
        ]
    }
}

/// A pre-rendered cycle of frames with their corners.
struct Scene {
    n: usize,
    width: usize,
    height: usize,
    frames: Vec<Array2<u8>>,
    corners: Vec<Vec<[f64; 2]>>,
}

impl Scene {
    fn render(n: usize) -> Scene {
        let (w, h) = frame_size(n);
        // texture raster over world coordinates [−M, w + M] × [−M, h + M], 1 texel/px
        const M: usize = 48;
        let (tw, th) = (w + 2 * M + 1, h + 2 * M + 1);
        let mut tex = vec![0f32; tw * th];
        for ty in 0..th {
            for tx in 0..tw {
                let (x, y) = (tx as f64 - M as f64, ty as f64 - M as f64);
                let v = 1.0 * (value_noise(x, y, 31.0, 11) - 0.5)
                    + 0.8 * (value_noise(x, y, 11.0, 12) - 0.5)
                    + 0.6 * (value_noise(x, y, 4.7, 13) - 0.5);
                let checker = if ((x / 16.0).floor() as i64 + (y / 16.0).floor() as i64) & 1 == 0 {
                    1.0
                } else {
                    -1.0
                };
                tex[ty * tw + tx] = (128.0 + 200.0 * v + 12.0 * checker) as f32;
            }
        }
        let sample = |x: f64, y: f64| -> f64 {
            let (x, y) = (
                (x + M as f64).clamp(0.0, (tw - 2) as f64),
                (y + M as f64).clamp(0.0, (th - 2) as f64),
            );
            let (ix, iy) = (x.floor() as usize, y.floor() as usize);
            let (fx, fy) = (x - ix as f64, y - iy as f64);
            let at = |xx: usize, yy: usize| tex[yy * tw + xx] as f64;
            let top = at(ix, iy) + fx * (at(ix + 1, iy) - at(ix, iy));
            let bot = at(ix, iy + 1) + fx * (at(ix + 1, iy + 1) - at(ix, iy + 1));
            top + fy * (bot - top)
        };

        let world = world_corners(n, w, h);

        let mut frames = Vec::with_capacity(CYCLE);
        let mut corners = Vec::with_capacity(CYCLE);
        for k in 0..CYCLE {
            let warp = Warp::of_frame(k, w, h);
            let mut img = Array2::<u8>::zeros((h, w));
            for y in 0..h {
                for x in 0..w {
                    let p = warp.inverse([x as f64, y as f64]);
                    let noise = 6.0 * (unit(x as u64, y as u64, 1000 + k as u64) - 0.5);
                    img[(y, x)] = (sample(p[0], p[1]) + noise).round().clamp(0.0, 255.0) as u8;
                }
            }
            let inside = |p: [f64; 2]| {
                p[0] >= 7.0 && p[0] <= w as f64 - 8.0 && p[1] >= 7.0 && p[1] <= h as f64 - 8.0
            };
            let mut cs = Vec::with_capacity(n + n / 10);
            for (i, &wp) in world.iter().enumerate() {
                if unit(i as u64, k as u64, 7) < DROPOUT {
                    continue;
                }
                let p = warp.forward(wp);
                // 0.25 px Gaussian localisation noise (Box–Muller)
                let u1 = 1.0 - unit(i as u64, k as u64, 8);
                let u2 = unit(i as u64, k as u64, 9);
                let rad = 0.25 * (-2.0 * u1.ln()).sqrt();
                let ang = 2.0 * std::f64::consts::PI * u2;
                let q = [p[0] + rad * ang.cos(), p[1] + rad * ang.sin()];
                if inside(q) {
                    cs.push(q);
                }
            }
            let extra = (SPURIOUS * n as f64).round() as usize;
            for e in 0..extra {
                let q = [
                    8.0 + unit(e as u64, k as u64, 20) * (w as f64 - 17.0),
                    8.0 + unit(e as u64, k as u64, 21) * (h as f64 - 17.0),
                ];
                // interleave them with the real corners, as a detector would
                let at = (unit(e as u64, k as u64, 22) * cs.len() as f64) as usize;
                cs.insert(at.min(cs.len()), q);
            }
            frames.push(img);
            corners.push(cs);
        }
        Scene {
            n,
            width: w,
            height: h,
            frames,
            corners,
        }
    }
}

static SCENES: [OnceLock<Scene>; 4] = [const { OnceLock::new() }; 4];

fn scene(n: usize) -> &'static Scene {
    let k = SIZES
        .iter()
        .position(|&s| s == n)
        .expect("n is one of SIZES");
    SCENES[k].get_or_init(|| Scene::render(n))
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Variant {
    KalmanPure,
    KalmanShadow,
    Affine,
}

const VARIANTS: [Variant; 3] = [Variant::KalmanPure, Variant::KalmanShadow, Variant::Affine];

impl Variant {
    fn name(self) -> &'static str {
        match self {
            Variant::KalmanPure => "kalman_pure",
            Variant::KalmanShadow => "kalman_shadow",
            Variant::Affine => "affine",
        }
    }

    /// The variant's config: no cap on live tracks (the scene sets the corner count), and
    /// `AFFINETRACK_SEARCH_RADIUS` / `AFFINETRACK_REFINE_WINDOW` / `AFFINETRACK_COHERENCE_PX`
    /// / `AFFINETRACK_BACKGROUND_KEEP_PX` / `AFFINETRACK_ROBUST_FIT_RESIDUAL` override the
    /// direct search's radius, the sub-pixel refinement's window, the motion-coherence
    /// threshold, the surround's kept matches and the regained consensus (0: off), and
    /// `AFFINETRACK_REFINE_BLEND` the refinement template's blend (1: the window alone), and
    /// `AFFINETRACK_SEARCH_RUNNING_MEAN=1` searches with the running mean, and
    /// `AFFINETRACK_REFINE_DROP=0` keeps the matches a refused alignment would drop, so that
    /// the step can be compared with and without them.
    fn config(self) -> Config {
        let env = |name: &str, default: usize| {
            std::env::var(name)
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(default)
        };
        let envf = |name: &str, default: f64| {
            std::env::var(name)
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(default)
        };
        let d0 = Config::default();
        let base = Config {
            max_tracks: usize::MAX >> 1,
            search_radius: env("AFFINETRACK_SEARCH_RADIUS", Config::default().search_radius),
            refine_window: env("AFFINETRACK_REFINE_WINDOW", Config::default().refine_window),
            coherence_px: envf("AFFINETRACK_COHERENCE_PX", d0.coherence_px),
            background_keep_px: envf("AFFINETRACK_BACKGROUND_KEEP_PX", d0.background_keep_px),
            robust_fit_residual: envf("AFFINETRACK_ROBUST_FIT_RESIDUAL", d0.robust_fit_residual),
            refine_blend: envf("AFFINETRACK_REFINE_BLEND", d0.refine_blend),
            search_running_mean: env("AFFINETRACK_SEARCH_RUNNING_MEAN", 0) == 1,
            refine_drop: env("AFFINETRACK_REFINE_DROP", 1) == 1,
            refine_drop_window: env("AFFINETRACK_REFINE_DROP_WINDOW", d0.refine_drop_window),
            search_new_tracks: env("AFFINETRACK_SEARCH_NEW_TRACKS", 1) == 1,
            ..Config::default()
        };
        match self {
            Variant::KalmanPure => Config {
                min_affine_corners: 1 << 40,
                basis_corners: 1 << 40,
                ..base
            },
            Variant::KalmanShadow => Config {
                apply_structure: false,
                ..base
            },
            Variant::Affine => base,
        }
    }

    /// The internal mode (`Tracker::mode`) the variant should be in after warm-up.
    fn expects_affine(self) -> bool {
        self != Variant::KalmanPure
    }
}

/// Per-runner counts, summed over the frames stepped (for the workload table).
#[derive(Default, Clone, Copy)]
struct Counts {
    frames: u64,
    off_mode: u64,
    detected: u64,
    matched: u64,
    forced: u64,
    rejected: u64,
    new: u64,
    tracks: u64,
}

/// A tracker stepping through a scene's cycle.
struct Runner {
    scene: &'static Scene,
    variant: Variant,
    tracker: Tracker,
    k: usize,
    counts: Counts,
}

impl Runner {
    fn new(scene: &'static Scene, variant: Variant) -> Runner {
        let tracker = Tracker::new(variant.config()).expect("valid config");
        let mut r = Runner {
            scene,
            variant,
            tracker,
            k: 0,
            counts: Counts::default(),
        };
        for _ in 0..WARMUP_FRAMES {
            r.step();
        }
        r.check_mode("after warm-up");
        r.counts = Counts::default();
        r
    }

    fn in_expected_mode(&self) -> bool {
        (self.tracker.state.mode == Mode::Affine) == self.variant.expects_affine()
    }

    fn check_mode(&self, when: &str) {
        if !self.in_expected_mode() {
            eprintln!(
                "WARNING: tracker/{}/{}: not in {} mode {when} (mode = {}); the numbers \
                 do not measure what they claim",
                self.variant.name(),
                self.scene.n,
                if self.variant.expects_affine() {
                    "AFFINE"
                } else {
                    "KALMAN"
                },
                self.tracker.state.mode as u8
            );
        }
    }

    /// One `Tracker::step` on the next frame of the cycle.
    #[inline]
    fn step(&mut self) -> FrameSummary {
        let f = self.k % CYCLE;
        self.k += 1;
        let view = GreyView::U8(self.scene.frames[f].view());
        let out = self
            .tracker
            .step(
                black_box(&view),
                black_box(&self.scene.corners[f]),
                [0.0, 0.0],
            )
            .expect("step succeeds");
        let off = u64::from(!self.in_expected_mode());
        let c = &mut self.counts;
        c.frames += 1;
        c.off_mode += off;
        c.detected += out.n_detected as u64;
        c.matched += out.n_matched as u64;
        c.forced += out.n_forced as u64;
        c.rejected += out.n_rejected as u64;
        c.new += out.n_new as u64;
        c.tracks += out.n_tracks as u64;
        out
    }
}

/// Set when a tracker bench routine ran (so the budget summary follows the filter).
static TRACKER_RAN: AtomicBool = AtomicBool::new(false);

fn bench_tracker(c: &mut Criterion) {
    let mut g = c.benchmark_group("tracker");
    g.sample_size(30);
    for &n in &SIZES {
        g.throughput(Throughput::Elements(n as u64));
        for &v in &VARIANTS {
            let mut runner: Option<Runner> = None;
            g.bench_function(BenchmarkId::new(v.name(), n), |b| {
                TRACKER_RAN.store(true, Ordering::Relaxed);
                let r = runner.get_or_insert_with(|| Runner::new(scene(n), v));
                b.iter(|| black_box(r.step()));
            });
            if let Some(r) = runner {
                if r.counts.off_mode > 0 {
                    eprintln!(
                        "WARNING: tracker/{}/{n}: {} of {} measured steps were not in the \
                         expected mode",
                        v.name(),
                        r.counts.off_mode,
                        r.counts.frames
                    );
                }
            }
        }
    }
    g.finish();
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let m = v.len();
    if m == 0 {
        f64::NAN
    } else if m % 2 == 1 {
        v[m / 2]
    } else {
        0.5 * (v[m / 2 - 1] + v[m / 2])
    }
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Criterion's median (ns per iteration) of `tracker/<variant>/<n>`, if written by this run.
fn criterion_median(variant: &str, n: usize, since: SystemTime) -> Option<f64> {
    let home = std::env::var_os("CRITERION_HOME")
        .map(std::path::PathBuf::from)
        .or_else(|| {
            std::env::var_os("CARGO_TARGET_DIR")
                .map(|d| std::path::PathBuf::from(d).join("criterion"))
        })
        .unwrap_or_else(|| {
            std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/criterion")
        });
    let path = home.join(format!("tracker/{variant}/{n}/new/estimates.json"));
    let meta = std::fs::metadata(&path).ok()?;
    if meta.modified().ok()? < since {
        return None;
    }
    let text = std::fs::read_to_string(&path).ok()?;
    let rest = &text[text.find("\"median\":")?..];
    let rest = &rest[rest.find("\"point_estimate\":")? + "\"point_estimate\":".len()..];
    let end = rest.find([',', '}'])?;
    rest[..end].trim().parse().ok()
}

fn process_start() -> SystemTime {
    static START: OnceLock<SystemTime> = OnceLock::new();
    *START.get_or_init(SystemTime::now)
}

/// Own timing of every (variant, n), interleaved round by round so machine noise hits all
/// alike; prints the 25 Hz budget table and the targets. Runs after the criterion groups
/// when `--bench` is given and the tracker benches were selected; AFFINETRACK_BUDGET=0
/// turns it off, AFFINETRACK_BUDGET_ROUNDS sets the rounds (default 12 cycles).
fn budget_summary() {
    let wanted = std::env::args().any(|a| a == "--bench") && TRACKER_RAN.load(Ordering::Relaxed);
    if !wanted || std::env::var("AFFINETRACK_BUDGET").is_ok_and(|v| v == "0") {
        return;
    }
    let rounds: usize = std::env::var("AFFINETRACK_BUDGET_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(12)
        .max(1);
    let (runners, mut times) = time_rounds(rounds);
    let med: Vec<f64> = times.iter_mut().map(|t| median(t)).collect();
    let p90: Vec<f64> = times.iter().map(|t| quantile(t, 0.9)).collect();
    print_budget_table(rounds, &med, &p90);
    print_criterion_medians();
    print_workload(&runners);
    print_targets(&med);
}

/// Index of the (n, variant) row in the runners / times of `time_rounds`.
fn row(n: usize, v: Variant) -> usize {
    SIZES.iter().position(|&s| s == n).unwrap() * VARIANTS.len()
        + VARIANTS.iter().position(|&x| x == v).unwrap()
}

/// One warmed-up runner per (n, variant) and its step times (ns), `rounds` interleaved
/// rounds of the cycle.
fn time_rounds(rounds: usize) -> (Vec<Runner>, Vec<Vec<f64>>) {
    let mut runners: Vec<Runner> = Vec::new();
    for &n in &SIZES {
        for &v in &VARIANTS {
            let mut r = Runner::new(scene(n), v);
            for _ in 0..2 * CYCLE {
                r.step();
            }
            r.counts = Counts::default();
            runners.push(r);
        }
    }
    let mut times: Vec<Vec<f64>> = vec![Vec::with_capacity(rounds * CYCLE); runners.len()];
    for _ in 0..rounds {
        for (r, t) in runners.iter_mut().zip(times.iter_mut()) {
            for _ in 0..CYCLE {
                let t0 = Instant::now();
                black_box(r.step());
                t.push(t0.elapsed().as_secs_f64() * 1e9);
            }
        }
    }
    (runners, times)
}

fn print_budget_table(rounds: usize, med: &[f64], p90: &[f64]) {
    let budget_ns = BUDGET.as_secs_f64() * 1e9;
    println!();
    println!(
        "══ 25 Hz budget: Tracker::step per frame (own timing: median of {} steps per row, \
         {rounds} interleaved rounds of the {CYCLE}-frame cycle) ══",
        rounds * CYCLE
    );
    println!(
        "{:>5}  {:>9}  {:<13}  {:>10}  {:>10}  {:>9}  {:>8}",
        "n", "frame", "variant", "median", "p90", "ns/corner", "budget"
    );
    for &n in &SIZES {
        let (w, h) = frame_size(n);
        for &v in &VARIANTS {
            let k = row(n, v);
            println!(
                "{:>5}  {:>9}  {:<13}  {:>7.3} ms  {:>7.3} ms  {:>9.0}  {:>7.2}%",
                n,
                format!("{w}x{h}"),
                v.name(),
                med[k] / 1e6,
                p90[k] / 1e6,
                med[k] / n as f64,
                100.0 * med[k] / budget_ns
            );
        }
    }
}

/// criterion's own medians, when this run wrote them.
fn print_criterion_medians() {
    let since = process_start();
    let crit: Vec<Option<f64>> = SIZES
        .iter()
        .flat_map(|&n| {
            VARIANTS
                .iter()
                .map(move |&v| criterion_median(v.name(), n, since))
        })
        .collect();
    if crit.iter().any(Option::is_some) {
        println!();
        println!("criterion median per step (ms), same rows:");
        println!(
            "{:>5}  {:>12}  {:>14}  {:>8}",
            "n", "kalman_pure", "kalman_shadow", "affine"
        );
        for (i, &n) in SIZES.iter().enumerate() {
            let cell = |j: usize| match crit[i * VARIANTS.len() + j] {
                Some(ns) => format!("{:.3}", ns / 1e6),
                None => "-".into(),
            };
            println!("{:>5}  {:>12}  {:>14}  {:>8}", n, cell(0), cell(1), cell(2));
        }
    }
}

fn print_workload(runners: &[Runner]) {
    println!();
    println!("workload per frame (means over the timed steps):");
    println!(
        "{:>5}  {:<13}  {:>8}  {:>8}  {:>7}  {:>8}  {:>6}  {:>7}  {:>9}",
        "n", "variant", "detected", "matched", "forced", "rejected", "new", "tracks", "off-mode"
    );
    for &n in &SIZES {
        for &v in &VARIANTS {
            let c = runners[row(n, v)].counts;
            let f = c.frames.max(1) as f64;
            println!(
                "{:>5}  {:<13}  {:>8.1}  {:>8.1}  {:>7.1}  {:>8.1}  {:>6.1}  {:>7.1}  {:>9}",
                n,
                v.name(),
                c.detected as f64 / f,
                c.matched as f64 / f,
                c.forced as f64 / f,
                c.rejected as f64 / f,
                c.new as f64 / f,
                c.tracks as f64 / f,
                c.off_mode
            );
        }
    }
}

fn print_targets(med: &[f64]) {
    let budget_ns = BUDGET.as_secs_f64() * 1e9;
    println!();
    println!("targets:");
    let a300 = med[row(300, Variant::Affine)];
    println!(
        "  full affine step at 300 corners < 0.5 ms: {:.3} ms -> {}",
        a300 / 1e6,
        if a300 < 0.5e6 { "HOLDS" } else { "FAILS" }
    );
    for &v in &VARIANTS {
        let per: Vec<f64> = [300, 1000, 3000]
            .iter()
            .map(|&n| med[row(n, v)] / n as f64)
            .collect();
        let (lo, hi) = per.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        });
        let ratio = hi / lo;
        let label = if v == Variant::Affine {
            "target"
        } else {
            "info"
        };
        println!(
            "  [{label}] {:<13} per-corner cost 300/1000/3000: {:.0}/{:.0}/{:.0} ns, max/min {:.2} \
             (flat within 1.5x: {})",
            v.name(),
            per[0],
            per[1],
            per[2],
            ratio,
            if ratio <= 1.5 { "HOLDS" } else { "FAILS" }
        );
    }
    let worst = med[row(3000, Variant::Affine)];
    println!(
        "  affine at 3000 corners uses {:.1}% of the 40 ms frame budget",
        100.0 * worst / budget_ns
    );
}

/// `AFFINETRACK_PROFILE=variant:n:frames[:phases]` (e.g. `affine:300:2000`): step one
/// tracker for `frames` frames after warm-up and print the mean time and workload, nothing
/// else (for callgrind); `:phases` adds the median and least time per cycle phase.
fn profile_run(spec: &str) {
    let parts: Vec<&str> = spec.split(':').collect();
    let v = VARIANTS
        .iter()
        .copied()
        .find(|v| Some(&v.name()) == parts.first())
        .unwrap_or(Variant::Affine);
    let n = parts
        .get(1)
        .and_then(|s| s.parse().ok())
        .filter(|n| SIZES.contains(n))
        .unwrap_or(300);
    let frames: usize = parts.get(2).and_then(|s| s.parse().ok()).unwrap_or(1000);
    let phases = parts.get(3) == Some(&"phases");
    let sc = scene(n);
    let mut r = Runner::new(sc, v);
    let mut per_phase: Vec<Vec<f64>> = vec![Vec::new(); CYCLE];
    let t0 = Instant::now();
    for _ in 0..frames {
        let phase = r.k % CYCLE;
        let t = Instant::now();
        black_box(r.step());
        if phases {
            per_phase[phase].push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    let dt = t0.elapsed().as_secs_f64() / frames as f64;
    if phases {
        println!("phase  median ms  min ms  (over {} cycles)", frames / CYCLE);
        for (k, t) in per_phase.iter_mut().enumerate() {
            let lo = t.iter().copied().fold(f64::INFINITY, f64::min);
            println!("{k:>5}  {:>9.3}  {:>6.3}", median(t), lo);
        }
    }
    r.check_mode("at the end");
    let c = r.counts;
    let f = c.frames.max(1) as f64;
    println!(
        "profile {}/{n} ({}x{}): {frames} frames, mean {:.3} ms/frame; per frame: detected \
         {:.1} matched {:.1} forced {:.1} rejected {:.1} new {:.1} tracks {:.1}, off-mode {}",
        v.name(),
        sc.width,
        sc.height,
        dt * 1e3,
        c.detected as f64 / f,
        c.matched as f64 / f,
        c.forced as f64 / f,
        c.rejected as f64 / f,
        c.new as f64 / f,
        c.tracks as f64 / f,
        c.off_mode
    );
}

criterion_group!(kalman_benches, bench_kalman);
criterion_group!(patch_benches, bench_patch);
criterion_group!(grid_benches, bench_grid);
criterion_group!(factor_benches, bench_factor);
criterion_group!(lstsq_benches, bench_lstsq);
criterion_group!(tracker_benches, bench_tracker);
criterion_group!(egomotion_benches, bench_egomotion);

/// The ego-motion estimator on a value-noise frame pair shifted by (23, -17) px, at
/// 640x480 and 1920x1080 (issue target: <= 1 ms and <= 2 ms per frame; the ratio to
/// cv2.phaseCorrelate on the same frames is in docs/egomotion.md,
/// `python benches/egomotion.py`).
fn bench_egomotion(c: &mut Criterion) {
    use affinetrack::egomotion::{EgoMotion, EgoParams};
    use affinetrack::patch::GreyView;
    let mut g = c.benchmark_group("egomotion");
    for (w, h) in [(640usize, 480usize), (1920, 1080)] {
        let texture = |x: f64, y: f64| {
            (255.0
                * (0.5 * value_noise(x, y, 24.0, 1)
                    + 0.3 * value_noise(x, y, 7.0, 2)
                    + 0.2 * value_noise(x, y, 3.0, 3))) as u8
        };
        let a = ndarray::Array2::from_shape_fn((h, w), |(y, x)| texture(x as f64, y as f64));
        let b = ndarray::Array2::from_shape_fn((h, w), |(y, x)| {
            texture(x as f64 - 23.0, y as f64 + 17.0)
        });
        let mut e = EgoMotion::new(EgoParams::default()).expect("default parameters");
        let box_ = Some([
            w as f64 * 0.3,
            h as f64 * 0.3,
            w as f64 * 0.7,
            h as f64 * 0.7,
        ]);
        e.estimate(&GreyView::U8(a.view()), box_);
        let mut flip = false;
        g.bench_function(format!("estimate_{w}x{h}"), |bch| {
            bch.iter(|| {
                flip = !flip;
                let f = if flip { &b } else { &a };
                black_box(e.estimate(&GreyView::U8(f.view()), box_))
            })
        });
    }
    g.finish();
}

/// `criterion_main!` plus the 25 Hz budget summary of the tracker benches (see
/// docs/benchmarks.md). `AFFINETRACK_PROFILE=variant:n:frames` skips criterion and only
/// steps one tracker (for valgrind/callgrind).
fn main() {
    if let Ok(spec) = std::env::var("AFFINETRACK_PROFILE") {
        profile_run(&spec);
        return;
    }
    process_start();
    kalman_benches();
    patch_benches();
    grid_benches();
    factor_benches();
    lstsq_benches();
    tracker_benches();
    egomotion_benches();
    Criterion::default().configure_from_args().final_summary();
    budget_summary();
}
