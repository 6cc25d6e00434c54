//! Criterion benches of the core pieces, one `criterion_group!` per area so that
//! further areas (the tracker) add a group and an entry in `criterion_main!`.
//!
//! Run: `cargo bench --bench core` (add a filter, e.g. `-- kalman`).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use numpy::ndarray::Array2;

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
                acc += kalman::mahalanobis2(black_box(p), r, black_box(x), *z).unwrap_or(0.0);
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
    g.bench_function("factorize_10x50", |b| {
        b.iter(|| factorize(black_box(&w), 2 * frames, pts, black_box(0.05)))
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

criterion_group!(kalman_benches, bench_kalman);
criterion_group!(patch_benches, bench_patch);
criterion_group!(grid_benches, bench_grid);
criterion_group!(factor_benches, bench_factor);
criterion_group!(lstsq_benches, bench_lstsq);
// ─── tracker: add `criterion_group!(tracker_benches, ...)` above and list it here
criterion_main!(
    kalman_benches,
    patch_benches,
    grid_benches,
    factor_benches,
    lstsq_benches
);
