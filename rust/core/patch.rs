//! Template patches and normalised cross-correlation over a grey frame.
//!
//! A patch is the square of side `2·half + 1` pixels around a corner, stored
//! row-major (dy outer, dx inner), with its mean removed and scaled to unit
//! Euclidean norm. The NCC of two such patches is then a plain dot product, equal
//! to OpenCV's `matchTemplate(..., TM_CCOEFF_NORMED)` at the aligned position.

use ndarray::{s, ArrayView2};

/// A borrowed grey frame: rows are y, columns are x, any strides (C order,
/// Fortran order, non-contiguous views and negative strides all work, without a
/// copy).
#[derive(Debug, Clone, Copy)]
pub enum GreyView<'a> {
    /// 8-bit grey levels.
    U8(ArrayView2<'a, u8>),
    /// Floating-point grey levels (any scale).
    F32(ArrayView2<'a, f32>),
}

impl GreyView<'_> {
    /// (rows, cols) = (height, width) in pixels.
    pub fn dim(&self) -> (usize, usize) {
        match self {
            GreyView::U8(a) => a.dim(),
            GreyView::F32(a) => a.dim(),
        }
    }
}

/// Side length `2·half + 1` of a patch, `None` on overflow.
pub fn patch_side(half: usize) -> Option<usize> {
    half.checked_mul(2)?.checked_add(1)
}

/// Clamp `c + d` to `[0, len − 1]` (border replicate); `len ≥ 1`.
#[inline]
fn clamp_index(c: i64, d: i64, len: usize) -> usize {
    let last = i64::try_from(len - 1).unwrap_or(i64::MAX);
    // The clamped value lies in [0, len − 1], so the conversion cannot fail.
    usize::try_from(c.saturating_add(d).clamp(0, last)).unwrap_or(0)
}

/// Copy the clamped (2h+1)² window around (cx, cy) into `out` (row-major) and
/// return the sum of its values, accumulated in index order. Monomorphised per
/// pixel type so the inner loop has no dispatch. A window inside the frame is
/// read row by row (as slices when rows are contiguous); one touching the border
/// is read pixel by pixel with clamped indices.
#[inline]
fn gather<T: Copy + Into<f64>>(
    a: &ArrayView2<T>,
    cx: i64,
    cy: i64,
    h: i64,
    out: &mut [f64],
) -> f64 {
    let (rows, cols) = a.dim();
    let mut sum = 0.0;
    // Fast path: the window lies inside the frame, no clamping needed.
    let inside = |c: i64, len: usize| {
        c.checked_sub(h).is_some_and(|lo| lo >= 0)
            && c.checked_add(h)
                .and_then(|hi| usize::try_from(hi).ok())
                .is_some_and(|hi| hi < len)
    };
    if inside(cx, cols) && inside(cy, rows) {
        let (x0, y0) = (clamp_index(cx, -h, cols), clamp_index(cy, -h, rows));
        let (x1, y1) = (clamp_index(cx, h, cols), clamp_index(cy, h, rows));
        // In bounds: checked just above.
        let win = a.slice(s![y0..=y1, x0..=x1]);
        for (row, dst) in win.outer_iter().zip(out.chunks_exact_mut(x1 - x0 + 1)) {
            match row.as_slice() {
                // Contiguous row (the usual C-order frame): plain slice loop.
                Some(src) => {
                    for (d, &p) in dst.iter_mut().zip(src) {
                        let v: f64 = p.into();
                        *d = v;
                        sum += v;
                    }
                }
                None => {
                    for (d, &p) in dst.iter_mut().zip(row.iter()) {
                        let v: f64 = p.into();
                        *d = v;
                        sum += v;
                    }
                }
            }
        }
        return sum;
    }
    let mut slots = out.iter_mut();
    for dy in -h..=h {
        let row = clamp_index(cy, dy, rows);
        for dx in -h..=h {
            let col = clamp_index(cx, dx, cols);
            let v: f64 = a.get((row, col)).map_or(0.0, |&p| p.into());
            if let Some(slot) = slots.next() {
                *slot = v;
            }
            sum += v;
        }
    }
    sum
}

/// Extract the normalised template patch centred on the pixel nearest (x, y).
///
/// ```text
/// cx = ⌊x + 0.5⌋, cy = ⌊y + 0.5⌋                      (as i64)
/// pᵢ = I[clamp(cy + dy), clamp(cx + dx)]              dy, dx ∈ [−half, half], dy outer
/// μ  = Σ pᵢ / n,  n = side²,  side = 2·half + 1
/// ss = Σ (pᵢ − μ)²
/// outᵢ = (pᵢ − μ) / √ss
/// ```
/// Pixel indices are clamped to the frame (border replicate). Returns `true` on
/// success; returns `false` and fills `out` with 0 when the patch is flat
/// (`ss ≤ 1e-12·n`), the frame is empty, x or y is not finite, or
/// `out.len() ≠ side²`. Sums run in index order. Allocates nothing.
pub fn extract_normalised(img: &GreyView, x: f64, y: f64, half: usize, out: &mut [f64]) -> bool {
    let (rows, cols) = img.dim();
    let side = match patch_side(half) {
        Some(s) => s,
        None => {
            out.fill(0.0);
            return false;
        }
    };
    if rows == 0
        || cols == 0
        || !(x.is_finite() && y.is_finite())
        || side.checked_mul(side) != Some(out.len())
    {
        out.fill(0.0);
        return false;
    }
    // cx = ⌊x + 0.5⌋, cy = ⌊y + 0.5⌋ (saturating for far-away points)
    let cx = (x + 0.5).floor() as i64;
    let cy = (y + 0.5).floor() as i64;
    let h = i64::try_from(half).unwrap_or(i64::MAX);
    // pᵢ = I[clamp(cy + dy), clamp(cx + dx)], Σ pᵢ
    let sum = match img {
        GreyView::U8(a) => gather(a, cx, cy, h, out),
        GreyView::F32(a) => gather(a, cx, cy, h, out),
    };
    normalise_with_sum(out, sum)
}

/// Make the samples in `out` a normalised patch in place: mean removed, unit norm, as
/// [`extract_normalised`] does with its pixels (`false` and zeros when flat, or empty).
pub fn normalise(out: &mut [f64]) -> bool {
    let sum = out.iter().sum();
    normalise_with_sum(out, sum)
}

fn normalise_with_sum(out: &mut [f64], sum: f64) -> bool {
    if out.is_empty() {
        return false;
    }
    // μ = Σ pᵢ / n
    let n = out.len() as f64;
    let mean = sum / n;
    // ss = Σ (pᵢ − μ)²
    let mut ss = 0.0;
    for v in out.iter_mut() {
        *v -= mean;
        ss += *v * *v;
    }
    if ss.is_nan() || ss <= 1e-12 * n {
        out.fill(0.0);
        return false;
    }
    // outᵢ = (pᵢ − μ) / √ss
    let norm = ss.sqrt();
    for v in out.iter_mut() {
        *v /= norm;
    }
    true
}

/// Bilinear samples of the (2k+1)² window around (x, y), row-major, into `out`; `false` if
/// any sample needs a pixel outside the frame (or x, y are not finite).
pub fn sample_window(img: &GreyView, x: f64, y: f64, k: usize, out: &mut [f64]) -> bool {
    match img {
        GreyView::U8(a) => sample_impl(a, x, y, k, out),
        GreyView::F32(a) => sample_impl(a, x, y, k, out),
    }
}

fn sample_impl<T: Copy + Into<f64>>(
    a: &ndarray::ArrayView2<T>,
    x: f64,
    y: f64,
    k: usize,
    out: &mut [f64],
) -> bool {
    let (rows, cols) = a.dim();
    if !(x.is_finite() && y.is_finite()) {
        return false;
    }
    let (fx, fy) = (x.floor(), y.floor());
    let (ax, ay) = (x - fx, y - fy);
    let k = k as f64;
    // every sample reads columns fx − k ..= fx + k + 1 and rows fy − k ..= fy + k + 1
    if fx - k < 0.0
        || fy - k < 0.0
        || fx + k + 1.0 > cols as f64 - 1.0
        || fy + k + 1.0 > rows as f64 - 1.0
    {
        return false;
    }
    let (x0, y0) = ((fx - k) as usize, (fy - k) as usize);
    let side = 2 * k as usize + 1;
    if out.len() != side * side {
        return false;
    }
    let (w00, w01, w10, w11) = (
        (1.0 - ay) * (1.0 - ax),
        (1.0 - ay) * ax,
        ay * (1.0 - ax),
        ay * ax,
    );
    for (r, dst) in out.chunks_exact_mut(side).enumerate() {
        let (top, bot) = (a.row(y0 + r), a.row(y0 + r + 1));
        match (top.as_slice(), bot.as_slice()) {
            // contiguous rows (the usual C-order frame): slices of side + 1 pixels
            (Some(t), Some(b)) => {
                let (t, b) = (&t[x0..x0 + side + 1], &b[x0..x0 + side + 1]);
                for (c, d) in dst.iter_mut().enumerate() {
                    let (p00, p01): (f64, f64) = (t[c].into(), t[c + 1].into());
                    let (p10, p11): (f64, f64) = (b[c].into(), b[c + 1].into());
                    *d = w00 * p00 + w01 * p01 + w10 * p10 + w11 * p11;
                }
            }
            _ => {
                for (c, d) in dst.iter_mut().enumerate() {
                    let p = |row: &ndarray::ArrayView1<T>, dx: usize| -> f64 {
                        row[x0 + c + dx].into()
                    };
                    *d = w00 * p(&top, 0) + w01 * p(&top, 1) + w10 * p(&bot, 0) + w11 * p(&bot, 1);
                }
            }
        }
    }
    true
}

/// Normalised cross-correlation of two normalised patches: `Σ aᵢ bᵢ`, summed in
/// index order (as a plain loop, or `np.dot` for short vectors, computes it).
/// In [−1, 1] for patches from [`extract_normalised`]; pairs of unequal length
/// are compared over the shorter one (callers never pass such pairs).
pub fn ncc(a: &[f64], b: &[f64]) -> f64 {
    // NCC = Σ aᵢ bᵢ
    a.iter().zip(b).fold(0.0, |acc, (x, y)| acc + x * y)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array2, ShapeBuilder};

    /// The obvious formula: crop (with clamping), then the zero-mean NCC.
    fn direct_ncc(img: &Array2<f64>, ax: i64, ay: i64, bx: i64, by: i64, half: i64) -> f64 {
        let (rows, cols) = img.dim();
        let px = |cx: i64, cy: i64| -> Vec<f64> {
            let mut v = Vec::new();
            for dy in -half..=half {
                for dx in -half..=half {
                    let r = (cy + dy).clamp(0, rows as i64 - 1) as usize;
                    let c = (cx + dx).clamp(0, cols as i64 - 1) as usize;
                    v.push(img[(r, c)]);
                }
            }
            v
        };
        let (a, b) = (px(ax, ay), px(bx, by));
        let n = a.len() as f64;
        let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
        let num: f64 = a.iter().zip(&b).map(|(x, y)| (x - ma) * (y - mb)).sum();
        let da: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
        let db: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
        num / (da * db).sqrt()
    }

    fn pseudo_image(rows: usize, cols: usize, seed: u64) -> Array2<u8> {
        let mut s = seed;
        Array2::from_shape_fn((rows, cols), |_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 56) as u8
        })
    }

    #[test]
    fn ncc_matches_direct_formula() {
        let img = pseudo_image(40, 50, 7);
        let imgf = img.mapv(f64::from);
        let view = GreyView::U8(img.view());
        let half = 4;
        let mut a = vec![0.0; 81];
        let mut b = vec![0.0; 81];
        for &(ax, ay, bx, by) in &[
            (10, 10, 12, 11),
            (0, 0, 49, 39),
            (25, 3, 26, 3),
            (47, 38, 2, 2),
        ] {
            assert!(extract_normalised(
                &view, ax as f64, ay as f64, half, &mut a
            ));
            assert!(extract_normalised(
                &view, bx as f64, by as f64, half, &mut b
            ));
            let got = ncc(&a, &b);
            let want = direct_ncc(&imgf, ax, ay, bx, by, half as i64);
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
        // Self-correlation is 1.
        assert!((ncc(&a, &a) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rounding_and_clamping() {
        let img = Array2::from_shape_fn((5, 6), |(r, c)| (10 * r + c) as f32);
        let view = GreyView::F32(img.view());
        let mut out = vec![0.0; 9];
        // (1.49, 0.5) → centre (1, 1): x rounds down, y rounds half up.
        assert!(extract_normalised(&view, 1.49, 0.5, 1, &mut out));
        let raw: Vec<f64> = [0, 1, 2, 10, 11, 12, 20, 21, 22]
            .iter()
            .map(|&v| v as f64)
            .collect();
        let mean = raw.iter().sum::<f64>() / 9.0;
        let norm = raw.iter().map(|v| (v - mean).powi(2)).sum::<f64>().sqrt();
        for (o, r) in out.iter().zip(&raw) {
            assert!((o - (r - mean) / norm).abs() < 1e-15);
        }
        // Far outside the frame: every pixel is the corner pixel → flat.
        assert!(!extract_normalised(&view, -1e300, 1e300, 1, &mut out));
        assert!(out.iter().all(|&v| v == 0.0));
        assert!(!extract_normalised(
            &view,
            f64::NAN,
            f64::INFINITY,
            1,
            &mut out
        ));
        // Top-left corner clamps to row/col 0 replicate.
        assert!(extract_normalised(&view, 0.0, 0.0, 1, &mut out));
    }

    #[test]
    fn strides_do_not_matter() {
        let img = pseudo_image(30, 20, 3);
        let fortran = {
            let mut f = Array2::<u8>::zeros((30, 20).f());
            f.assign(&img);
            f
        };
        let mut a = vec![0.0; 49];
        let mut b = vec![0.0; 49];
        assert!(extract_normalised(
            &GreyView::U8(img.view()),
            7.2,
            11.8,
            3,
            &mut a
        ));
        assert!(extract_normalised(
            &GreyView::U8(fortran.view()),
            7.2,
            11.8,
            3,
            &mut b
        ));
        assert_eq!(a, b);
        // A strided, reversed view: element (r, c) of the view is img[(2r, 19 − c)].
        let big = pseudo_image(60, 20, 5);
        let view = big.slice(ndarray::s![..;2, ..;-1]);
        let owned = view.to_owned();
        assert!(extract_normalised(&GreyView::U8(view), 4.0, 4.0, 3, &mut a));
        assert!(extract_normalised(
            &GreyView::U8(owned.view()),
            4.0,
            4.0,
            3,
            &mut b
        ));
        assert_eq!(a, b);
    }

    #[test]
    fn bilinear_samples_on_the_grid_normalise_to_the_extracted_patch() {
        // at an integer position the bilinear window is the pixels themselves, so its
        // normalised samples are the extracted patch; flat or empty samples are refused
        let img = Array2::from_shape_fn((12, 12), |(r, c)| ((r * 7 + c * 3) % 11) as u8);
        let v = GreyView::U8(img.view());
        let (mut a, mut b) = (vec![0.0; 25], vec![0.0; 25]);
        assert!(extract_normalised(&v, 5.0, 6.0, 2, &mut a));
        assert!(sample_window(&v, 5.0, 6.0, 2, &mut b) && normalise(&mut b));
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-12, "{x} {y}");
        }
        let mut flat = vec![3.0; 25];
        assert!(!normalise(&mut flat) && flat.iter().all(|&x| x == 0.0));
        assert!(!normalise(&mut []));
        // half a pixel right: the mean of two neighbouring columns
        assert!(sample_window(&v, 5.5, 6.0, 0, &mut b[..1]));
        let want = 0.5 * (f64::from(img[(6, 5)]) + f64::from(img[(6, 6)]));
        assert!((b[0] - want).abs() < 1e-12);
    }

    #[test]
    fn flat_and_bad_sizes() {
        let img = Array2::<u8>::from_elem((10, 10), 7);
        let mut out = vec![1.0; 25];
        assert!(!extract_normalised(
            &GreyView::U8(img.view()),
            5.0,
            5.0,
            2,
            &mut out
        ));
        assert!(out.iter().all(|&v| v == 0.0));
        let mut wrong = vec![1.0; 24];
        assert!(!extract_normalised(
            &GreyView::U8(img.view()),
            5.0,
            5.0,
            2,
            &mut wrong
        ));
        let empty = Array2::<u8>::zeros((0, 4));
        assert!(!extract_normalised(
            &GreyView::U8(empty.view()),
            0.0,
            0.0,
            2,
            &mut out
        ));
        assert!(!extract_normalised(
            &GreyView::U8(img.view()),
            0.0,
            0.0,
            usize::MAX,
            &mut out
        ));
    }
}
