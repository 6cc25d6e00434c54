//! Tracks that outlive the detector: a filtered track that took no corner this frame (seen in
//! the previous frame or predicted since; with `search_new_tracks` also a new track, born
//! the frame before, whose only bound is the search radius, when it lies in the frame's
//! detection region, climbed from where its neighbours moved: `new_track_centres`) is
//! searched for directly: its template's correlation
//! with the frame is climbed from the prediction over integer offsets (each step to the best of
//! the 3×3 neighbourhood, within `search_radius` px, centres on the frame only). The peak,
//! inside the Kalman gate and refined to sub-pixel by a parabola through its neighbours on each
//! axis (unless flat: `FLAT_CURVATURE`), becomes a *searched* corner owned by the track when it
//! correlates at least `search_correlation` (for a track of the object set seen in the previous
//! frame while the structure tests its match, its last match's correlation less
//! `CORRELATION_DROP`, down to `search_correlation_object`: `least_correlation`). Searched
//! corners are appended after the detections (index ≥ the frame's corner count): the structure
//! tests them like any match (outlier rejection) and they never start a track. The template
//! stays the last detection's patch (no drift from searching on searches) until the appearance
//! has changed while the match is still certain: a searched peak correlating at least
//! `search_correlation` but less than `REFRESH_MARGIN` above it refreshes the template from the
//! frame's patch at its grid peak, as a detection there would, when that patch still correlates
//! at least `REFRESH_BIRTH` with the track's first detection's patch (once the track is
//! observed: a match the structure rejects refreshes nothing). A searched corner within
//! `DUPLICATE_PX` of a corner another track holds is dropped (no two tracks on one point).
//! With `search_running_mean` the climb and the thresholds correlate, instead of the
//! template, the normalised centre of the track's refinement template (the running mean of
//! its aligned windows, searched matches included) when it has one ([`centre_of`]); the
//! refresh tests stay those of the template.

use nalgebra::Vector2;

use crate::config::Config;
use crate::core::patch::{self, GreyView};
use crate::track::background::median;
use crate::track::gate::Gate;
use crate::track::refine;
use crate::track::scratch::Scratch;
use crate::track::state::{Mode, TrackerState};

/// A searched corner closer than this (px) to a corner another track holds is dropped.
pub const DUPLICATE_PX: f64 = 1.0;

/// Whether `a` lies within `DUPLICATE_PX` of `b`: the per-axis test first (necessary, and
/// far cheaper than `hypot` over a frame's searched corners), then the distance.
#[inline]
pub fn near(a: [f64; 2], b: [f64; 2]) -> bool {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    dx.abs() < DUPLICATE_PX && dy.abs() < DUPLICATE_PX && dx.hypot(dy) < DUPLICATE_PX
}

/// The parabola refines a peak only when its curvature (the second difference of the
/// correlation) is below −this: a flatter peak (equal neighbours, whose difference is
/// rounding) stays on its integer offset.
pub const FLAT_CURVATURE: f64 = 1e-9;

/// A searched peak that correlates with its track's template at least
/// `search_correlation` and less than this above it refreshes the template (module doc):
/// a template kept since its last detection while the track was found by search alone
/// falls slowly below the threshold as the view changes (on cmu_hotel most first misses of
/// a structured track were such templates, ≥ 10 frames old, peaking at 0.90–0.95).
pub const REFRESH_MARGIN: f64 = 0.01;

/// A refreshing patch must correlate at least this with the track's birth template
/// (`tmpl0`, its first detection's patch): the refreshes may follow a view that changes,
/// not walk away from the corner the track was born on. Measured on the scene family
/// (benches/compare.py's, seeds 1–5, all tracks, 2026-12-24): refreshing without this test
/// raised the false rate at seven of its eight levels (e.g. old/static 4.51 → 4.86 %,
/// dense/pan 4.21 → 4.53 %); with 0.9 every level lies within −0.17…+0.11 points of the
/// search without refreshes (old/static 4.62 %, dense/pan 4.25 %).
pub const REFRESH_BIRTH: f64 = 0.9;

/// A track's last match correlated with its template at most this much less than the
/// search's peak must: a drop beyond it is an abrupt change (an occluder's edge).
pub const CORRELATION_DROP: f64 = 0.03;

/// The least correlation a searched peak needs: `search_correlation`; for a track of the
/// object set while the structure tests its match (`object`), its last match's
/// correlation `last` less `CORRELATION_DROP`, between `search_correlation_object` and
/// `search_correlation` (`last` ≤ 0: no history, as in a state saved before it).
pub fn least_correlation(cfg: &Config, object: bool, last: f64) -> f64 {
    if !object || last <= 0.0 {
        return cfg.search_correlation;
    }
    (last - CORRELATION_DROP)
        .min(cfg.search_correlation)
        .max(cfg.search_correlation_object)
}

/// The normalised central `side`² window of an `m`² refinement template (`ring`, raw
/// intensities) into `out`; false (and `out` unusable) for a track without a template
/// (zeros) or a flat window.
fn centre_of(ring: &[f64], m: usize, side: usize, out: &mut [f64]) -> bool {
    if !refine::has_template(ring) {
        return false;
    }
    let o = (m - side) / 2;
    for r in 0..side {
        out[r * side..(r + 1) * side]
            .copy_from_slice(&ring[(r + o) * m + o..(r + o) * m + o + side]);
    }
    patch::normalise(out)
}

/// One track's climb (`climb`): the prediction's pixel, the grid peak's offset and its
/// correlation, whether the track's gate excludes the peak, the sub-pixel peak, the
/// threshold, and the correlation there when the grid peak is inside the gate and below
/// the threshold (NaN otherwise or when the bilinear patch is flat).
#[derive(Debug)]
pub struct Climb {
    i: usize,
    c: [f64; 2],
    b: [i64; 2],
    best: f64,
    excluded: bool,
    z: [f64; 2],
    least: f64,
    at_z: f64,
}

/// Per-thread work space of the climbs.
#[derive(Default)]
struct ClimbBuf {
    ncc: Vec<f64>,
    patch: Vec<f64>,
    mean: Vec<f64>,
}

/// Climb track `i`'s template correlation from its prediction (the module doc); None for a
/// track whose gate is singular. Reads only the frame, the track and the config, so the
/// tracks' climbs run in parallel (rayon) and give what one thread gives.
fn climb(
    st: &TrackerState,
    sc: &Scratch,
    img: &GreyView,
    i: usize,
    buf: &mut ClimbBuf,
) -> Option<Climb> {
    let cfg = &st.cfg;
    let s = &st.store;
    let rad = cfg.search_radius as i64;
    let r = cfg.measurement_sigma * cfg.measurement_sigma;
    let half = cfg.patch_size / 2;
    let side2 = cfg.patch_size * cfg.patch_size;
    let w = (2 * rad + 3) as usize; // the search window plus a ring for the parabola
    let (rows, cols) = img.dim();
    let (rows_max, cols_max) = (rows as f64 - 1.0, cols as f64 - 1.0);
    let structure_tests = cfg.apply_structure && st.mode == Mode::Affine;
    // `search_running_mean`: the centre of the refinement template (side
    // template_window + 2)
    let (m, m2) = (cfg.template_window() + 2, st.dims().refine);
    let running = cfg.search_running_mean && m2 > 0 && cfg.refine_window >= cfg.patch_size;
    // a new track (born the frame before, no filter yet; `search_new_tracks`) has no
    // gate: its search radius is its only bound, as a birth's matching has
    // `init_search_radius`
    let g = if s.has_filter[i] {
        Some(Gate::innovation(&s.p[i], r)?)
    } else {
        None
    };
    buf.patch.resize(side2, 0.0);
    buf.mean.resize(side2, 0.0);
    let p = if s.has_filter[i] {
        sc.pred[i]
    } else {
        sc.search_near.centre[i]
    };
    let (cx, cy) = ((p[0] + 0.5).floor(), (p[1] + 0.5).floor());
    let mut tmpl = &s.tmpl[i * side2..(i + 1) * side2];
    if running
        && centre_of(
            &s.lk[i * m2..(i + 1) * m2],
            m,
            cfg.patch_size,
            &mut buf.mean,
        )
    {
        tmpl = &buf.mean;
    }
    // hill-climb the template correlation from the prediction: evaluate the 3×3
    // neighbourhood of the current offset (memoised in the (2 rad + 3)² window), move
    // to its best (row-major, strictly better) while that stays within rad
    buf.ncc.clear();
    buf.ncc.resize(w * w, f64::NAN);
    let idx = |dx: i64, dy: i64| ((dy + rad + 1) as usize) * w + (dx + rad + 1) as usize;
    let (mut bx, mut by) = (0i64, 0i64);
    loop {
        let mut next = (bx, by);
        // the centre first (it is what a neighbour must beat), then row-major
        let centre_first = [(bx, by)]
            .into_iter()
            .chain((by - 1..=by + 1).flat_map(|ny| (bx - 1..=bx + 1).map(move |nx| (nx, ny))));
        for (nx, ny) in centre_first {
            let k = idx(nx, ny);
            if buf.ncc[k].is_nan() {
                let (x, y) = (cx + nx as f64, cy + ny as f64);
                // a centre off the frame correlates border-replicated pixels (ties
                // that only rounding breaks): it is no candidate
                let inside = x >= 0.0 && y >= 0.0 && x <= cols_max && y <= rows_max;
                buf.ncc[k] = if inside && patch::extract_normalised(img, x, y, half, &mut buf.patch)
                {
                    patch::ncc(tmpl, &buf.patch)
                } else {
                    f64::NEG_INFINITY
                };
            }
            if nx.abs() <= rad && ny.abs() <= rad && buf.ncc[k] > buf.ncc[idx(next.0, next.1)] {
                next = (nx, ny);
            }
        }
        if next == (bx, by) {
            break;
        }
        (bx, by) = next;
    }
    let d = Vector2::new(cx + bx as f64 - p[0], cy + by as f64 - p[1]);
    let best = buf.ncc[idx(bx, by)];
    // the lowered threshold only for a track seen in the previous frame: its last
    // correlation is one frame old (after misses, the corner may be under an occluder)
    let object = structure_tests && s.admitted[i] && s.missed[i] == 0;
    let least = least_correlation(cfg, object, s.ncc[i]);
    let excluded = g.as_ref().is_some_and(|g| g.excludes(&d, cfg.gate_chi2));
    // the climb evaluated the 3×3 around the peak: its neighbours are known
    let at = |dx: i64, dy: i64| buf.ncc[idx(dx, dy)];
    let sub = |m: f64, c: f64, p: f64| {
        let den = m - 2.0 * c + p;
        if den < -FLAT_CURVATURE && m.is_finite() && p.is_finite() {
            (0.5 * (m - p) / den).clamp(-0.5, 0.5)
        } else {
            0.0
        }
    };
    let ox = sub(at(bx - 1, by), best, at(bx + 1, by));
    let oy = sub(at(bx, by - 1), best, at(bx, by + 1));
    let z = [cx + bx as f64 + ox, cy + by as f64 + oy];
    // a peak below the threshold on the pixel grid is judged again at its sub-pixel
    // position (a corner between two pixels correlates less on either): the template
    // against the bilinear patch centred there
    let mut at_z = f64::NAN;
    if !excluded
        && best < least
        && patch::sample_window(img, z[0], z[1], half, &mut buf.patch)
        && patch::normalise(&mut buf.patch)
    {
        at_z = patch::ncc(tmpl, &buf.patch);
    }
    Some(Climb {
        i,
        c: [cx, cy],
        b: [bx, by],
        best,
        excluded,
        z,
        least,
        at_z,
    })
}

/// Neighbours a new track's search centre is taken from (`new_track_centres`).
pub const CENTRE_NEIGHBOURS: usize = 8;
/// Only tracks within this distance (px, last positions) are a new track's neighbours.
pub const CENTRE_RADIUS: f64 = 40.0;
/// A new track needs at least this many neighbours for a centre of its own.
pub const CENTRE_LEAST: usize = 2;

/// Whether `p` lies in `region` (x0 ≤ x < x1, y0 ≤ y < y1; None: everywhere).
fn in_region(region: Option<[f64; 4]>, p: [f64; 2]) -> bool {
    region.is_none_or(|r| p[0] >= r[0] && p[0] < r[2] && p[1] >= r[1] && p[1] < r[3])
}

/// Each track's search centre into `sc.search_near.centre`: its prediction, but for a new
/// track (no filter) its last position moved by the median displacement (per axis) of its
/// `CENTRE_NEIGHBOURS` nearest tracks within `CENTRE_RADIUS` px (last positions; ties:
/// lower index) that took a detection this frame and were seen in the previous one, when
/// it has at least `CENTRE_LEAST` of them: a new track moves with what is around it, not
/// with the ego-motion alone.
fn new_track_centres(st: &TrackerState, sc: &mut Scratch, ext: &[[f64; 2]]) {
    let s = &st.store;
    let nb = &mut sc.search_near;
    nb.centre.clear();
    nb.centre.extend_from_slice(&sc.pred);
    nb.xs.clear();
    nb.ys.clear();
    nb.d.clear();
    for i in 0..s.len() {
        let j = sc.assign.track[i];
        if j < 0 || s.missed[i] != 0 {
            continue;
        }
        let (p, z) = (s.pos[i], ext[j as usize]);
        nb.xs.push(p[0]);
        nb.ys.push(p[1]);
        nb.d.push([z[0] - p[0], z[1] - p[1]]);
    }
    if nb.xs.len() < CENTRE_LEAST {
        return;
    }
    nb.grid.rebuild(&nb.xs, &nb.ys, CENTRE_RADIUS);
    for &i in &sc.search_todo {
        if s.has_filter[i] {
            continue;
        }
        let (x, y) = (s.pos[i][0], s.pos[i][1]);
        let (xs, ys) = (&nb.xs, &nb.ys);
        nb.grid.nearest_within(
            xs,
            ys,
            x,
            y,
            CENTRE_RADIUS,
            None,
            CENTRE_NEIGHBOURS,
            &mut nb.near,
        );
        if nb.near.len() < CENTRE_LEAST {
            continue;
        }
        nb.disp.clear();
        nb.disp.extend(nb.near.iter().map(|&(_, b)| nb.d[b]));
        // the median per axis, as the surround's background displacement
        let (mx, my) = (median(&mut nb.disp, 0), median(&mut nb.disp, 1));
        nb.centre[i] = [s.pos[i][0] + mx, s.pos[i][1] + my];
    }
}

/// Append a searched corner to `ext` for every track found; `ext` holds the frame's
/// corners on entry. Extends `sc.assign.owner` to match (the detections' patches, valid
/// flags and grid stay those of the frame's corners). The climbs run in parallel
/// (`climb`); what they find is taken in track order, as one thread would.
pub fn run(st: &TrackerState, sc: &mut Scratch, img: &GreyView, ext: &mut Vec<[f64; 2]>) -> usize {
    use rayon::prelude::*;
    let cfg = &st.cfg;
    let rad = cfg.search_radius as i64;
    let n_real = ext.len();
    sc.n_real = n_real;
    sc.search_best.clear();
    sc.search_best.resize(st.store.len(), 0.0);
    sc.weak.clear();
    sc.weak.resize(st.store.len(), false);
    sc.search_refresh.clear();
    sc.search_tmpl.clear();
    if rad == 0 {
        return 0;
    }
    let s = &st.store;
    let half = cfg.patch_size / 2;
    let side2 = cfg.patch_size * cfg.patch_size;
    sc.search_todo.clear();
    sc.search_todo.extend((0..s.len()).filter(|&i| {
        sc.assign.track[i] < 0
            && (s.has_filter[i] || (cfg.search_new_tracks && in_region(sc.region, s.pos[i])))
    }));
    if cfg.search_new_tracks {
        new_track_centres(st, sc, ext);
    }
    let mut climbs = std::mem::take(&mut sc.search_climbs);
    {
        let scr: &Scratch = sc;
        scr.search_todo
            .par_iter()
            .map_init(ClimbBuf::default, |buf, &i| climb(st, scr, img, i, buf))
            .collect_into_vec(&mut climbs);
    }
    let mut found = 0;
    for c in climbs.iter().flatten() {
        let i = c.i;
        let mut best = c.best;
        sc.search_best[i] = best;
        if c.excluded {
            continue;
        }
        let z = c.z;
        if best < c.least {
            if !c.at_z.is_nan() {
                best = best.max(c.at_z);
                sc.search_best[i] = best;
            }
            if best < c.least {
                continue;
            }
        }
        // not onto a corner another track holds (a detection, or a searched one)
        let mut taken = false;
        sc.det
            .grid
            .for_each_in_box(z[0] - 1.0, z[1] - 1.0, z[0] + 1.0, z[1] + 1.0, |j| {
                taken |= sc.assign.owner[j] >= 0 && near(ext[j], z);
            });
        taken |= ext[n_real..].iter().any(|e| near(*e, z));
        if taken {
            continue;
        }
        // the searched corner, owned by track i (no detection patch: a searched corner
        // starts no track and is never a candidate of another track)
        let j = ext.len();
        // the appearance has changed, the match is certain and the patch at the grid peak
        // is still the birth's corner: it becomes the template once the track is observed
        // (`update.rs`)
        let k0 = sc.search_tmpl.len();
        sc.search_tmpl.resize(k0 + side2, 0.0);
        let (gx, gy) = (c.c[0] + c.b[0] as f64, c.c[1] + c.b[1] as f64);
        let refresh = best >= cfg.search_correlation
            && best < cfg.search_correlation + REFRESH_MARGIN
            && patch::extract_normalised(img, gx, gy, half, &mut sc.search_tmpl[k0..])
            && patch::ncc(&s.tmpl0[i * side2..(i + 1) * side2], &sc.search_tmpl[k0..])
                >= REFRESH_BIRTH;
        sc.search_refresh.push(refresh);
        ext.push(z);
        sc.assign.owner.push(i as i64);
        sc.assign.track[i] = j as i64;
        sc.weak[i] = best < cfg.search_correlation;
        found += 1;
    }
    sc.search_climbs = climbs;
    found
}
