//! Sub-pixel positions (issue "Real video", item 2): every match a track takes this frame
//! (a Kalman-matched detection or a searched corner) is aligned to the track's own
//! refinement template by translation Lucas–Kanade (inverse compositional), and the
//! reported position is the blend `refine_weight · aligned + (1 − refine_weight) · match`.
//!
//! The template is the `refine_window`² window around the track's last observed position
//! in the frame it was observed in, sampled bilinearly (with a one-pixel ring for the
//! gradients; `lk` column, zeros = none). The alignment follows the same physical point
//! from frame to frame, as a KLT does; the blend pulls it back towards the detection every
//! frame, so the point cannot drift away from the corner (an error of the alignment
//! decays by the factor `refine_weight` per frame instead of accumulating). An alignment
//! that does not converge inside the frame, on a flat or edge-like template
//! (`MIN_CONDITION`), that lands farther than `REFINE_GATE_PX` from the match, or whose
//! window correlates less than `REFINE_MIN_NCC` with the template at the last iteration (an
//! occluder's edge in it) leaves the match as it is.
//!
//! Arithmetic (the twin `affinetrack.reference` does the same, docs/algorithm.md): with
//! h = refine_window / 2 and R the (2h+3)² ring template, T = R's inner (2h+1)² window,
//! gx = (R[r, c+1] − R[r, c−1]) / 2, gy likewise, both made zero-mean, H = Σ [gx gx, gx gy;
//! gx gy, gy gy]; per iteration (at most `REFINE_ITERATIONS`), I = the window around p,
//! e = (I − mean I) · ‖T − mean T‖ / ‖I − mean I‖ − (T − mean T) (gain and offset removed),
//! Δ = H⁻¹ Σ [gx e, gy e], p ← p − Δ; stop when |Δ|² < `REFINE_STOP2`; accepted when the
//! last iteration's 1 − Σe² / (2 ‖T − mean T‖²) ≥ `REFINE_MIN_NCC`.
//!
//! With `refine_drop` (the default) a refusal is also evidence against the match itself: a
//! track outside the object set (the structure vouches for no match of its) whose template
//! is refused — its window correlates less than `REFINE_MIN_NCC` with the template at the
//! last iteration, or the alignment lands farther than `REFINE_GATE_PX` from the match —
//! loses its match, as the motion coherence drops one: it is `predicted` this frame and
//! its corner is free. A refusal that says nothing about the match (no template yet, a
//! flat or edge-like template, a window leaving the frame) drops nothing. Such a track
//! (outside the object set) is aligned in the wider `refine_drop_window` (its position
//! too), the central part of the same template: a match that slid off its corner misfits
//! more of a wider window; the object set keeps `refine_window`. The template is stored
//! at the wider side (`Config::template_window`), so a track admitted to the object set
//! goes on with its own running mean.

use crate::core::patch::{sample_window, GreyView};
use crate::track::scratch::Scratch;
use crate::track::state::{TrackState, TrackerState};

/// Most Lucas–Kanade iterations per match.
pub const REFINE_ITERATIONS: usize = 5;
/// The iterations stop once a step is shorter than 0.01 px (|Δ|² below this).
pub const REFINE_STOP2: f64 = 1e-4;
/// An aligned position farther than this (px) from the match is not used.
pub const REFINE_GATE_PX: f64 = 3.0;
/// The template's gradient matrix H must have det H ≥ this · (trace H)² (the ratio of its
/// eigenvalues above ~1e-4: a corner, not an edge or a flat patch).
pub const MIN_CONDITION: f64 = 1e-4;
/// The aligned window must correlate with the template at least this much at the last
/// iteration (1 − Σe² / (2 ‖T − mean T‖²), the NCC there): a window an occluder's edge
/// has entered is left at its detection.
pub const REFINE_MIN_NCC: f64 = 0.9;

/// Whether a track holds a refinement template: one without (none taken yet, or its
/// window left the frame) has zeros.
pub fn has_template(ring: &[f64]) -> bool {
    ring.iter().any(|&v| v != 0.0)
}

/// Whether a (big+2)² template holds the wider window: any sample outside its central
/// (w+2)² (a track whose wider window left the frame keeps the narrow one alone, zeros
/// around it; `capture`).
pub fn has_wide(ring: &[f64], big: usize, w: usize) -> bool {
    if big == w {
        return true;
    }
    let (m, o) = (big + 2, (big - w) / 2);
    (0..m).any(|r| (0..m).any(|c| !in_centre(r, c, o, w + 2) && ring[r * m + c] != 0.0))
}

/// Whether sample (r, c) of a wide template lies in its central `side`² (offset `o`).
#[inline]
fn in_centre(r: usize, c: usize, o: usize, side: usize) -> bool {
    r >= o && r < o + side && c >= o && c < o + side
}

/// Why an alignment was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// The template is flat or edge-like (`MIN_CONDITION`), or there is none (zeros).
    Condition,
    /// A window left the frame, or was flat.
    Window,
    /// The alignment landed farther than `REFINE_GATE_PX` from the match.
    Gate,
    /// The window correlated less than `REFINE_MIN_NCC` with the template.
    Correlation,
}

impl Refusal {
    /// Whether the refusal is evidence against the match (`refine_drop`): the template
    /// was compared with the frame and did not fit there.
    pub fn against_match(self) -> bool {
        matches!(self, Refusal::Gate | Refusal::Correlation)
    }
}

/// Align `ring` (the (w+2)² template) in `img` starting at `z`; the aligned position, or
/// why not (see the module docs). `buf` holds four w² work arrays.
pub fn align(
    img: &GreyView,
    ring: &[f64],
    w: usize,
    z: [f64; 2],
    buf: &mut Vec<f64>,
) -> Result<[f64; 2], Refusal> {
    align_centre(img, ring, w, w, z, buf)
}

/// [`align`] with the central (w+2)² of `ring`, a (big+2)² template (w ≤ big, both odd).
pub fn align_centre(
    img: &GreyView,
    ring: &[f64],
    big: usize,
    w: usize,
    z: [f64; 2],
    buf: &mut Vec<f64>,
) -> Result<[f64; 2], Refusal> {
    let (m, n, o) = (big + 2, w * w, (big - w) / 2);
    buf.resize(4 * n, 0.0);
    let (t, rest) = buf.split_at_mut(n);
    let (gx, rest) = rest.split_at_mut(n);
    let (gy, im) = rest.split_at_mut(n);
    let (mut sx, mut sy) = (0.0, 0.0);
    for r in 0..w {
        for c in 0..w {
            let k = r * w + c;
            let (rr, cc) = (r + 1 + o, c + 1 + o);
            t[k] = ring[rr * m + cc];
            gx[k] = 0.5 * (ring[rr * m + cc + 1] - ring[rr * m + cc - 1]);
            gy[k] = 0.5 * (ring[(rr + 1) * m + cc] - ring[(rr - 1) * m + cc]);
            sx += gx[k];
            sy += gy[k];
        }
    }
    let nf = n as f64;
    let (mx, my) = (sx / nf, sy / nf);
    let (mut hxx, mut hxy, mut hyy, mut st) = (0.0, 0.0, 0.0, 0.0);
    for k in 0..n {
        gx[k] -= mx;
        gy[k] -= my;
        hxx += gx[k] * gx[k];
        hxy += gx[k] * gy[k];
        hyy += gy[k] * gy[k];
        st += t[k];
    }
    let det = hxx * hyy - hxy * hxy;
    let tr = hxx + hyy;
    if !(det > 0.0 && det >= MIN_CONDITION * tr * tr) {
        return Err(Refusal::Condition);
    }
    let tm = st / nf;
    let mut tss = 0.0;
    for v in t.iter_mut() {
        *v -= tm;
        tss += *v * *v;
    }
    let tn = tss.sqrt();
    let mut p = z;
    let mut ncc = f64::NEG_INFINITY;
    for _ in 0..REFINE_ITERATIONS {
        if !sample_window(img, p[0], p[1], w / 2, im) {
            return Err(Refusal::Window);
        }
        let si: f64 = im.iter().sum();
        let imean = si / nf;
        let mut iss = 0.0;
        for v in im.iter_mut() {
            *v -= imean;
            iss += *v * *v;
        }
        if iss.is_nan() || iss <= 1e-12 * nf {
            return Err(Refusal::Window);
        }
        let gain = tn / iss.sqrt();
        let (mut bx, mut by, mut ee) = (0.0, 0.0, 0.0);
        for k in 0..n {
            let e = im[k] * gain - t[k];
            bx += gx[k] * e;
            by += gy[k] * e;
            ee += e * e;
        }
        ncc = 1.0 - ee / (2.0 * tss);
        let dx = (hyy * bx - hxy * by) / det;
        let dy = (hxx * by - hxy * bx) / det;
        p = [p[0] - dx, p[1] - dy];
        let moved = (p[0] - z[0]).hypot(p[1] - z[1]);
        if moved.is_nan() || moved > REFINE_GATE_PX {
            return Err(Refusal::Gate);
        }
        if dx * dx + dy * dy < REFINE_STOP2 {
            break;
        }
    }
    if ncc >= REFINE_MIN_NCC {
        Ok(p)
    } else {
        Err(Refusal::Correlation)
    }
}

/// Refine every match of this frame (one-to-one, so a corner is refined for the one track
/// that took it) into `sc.refined` (by corner; NaN = not refined); `ext` is left as it is,
/// so every stage after this one sees the detections, and [`report`] puts the refined
/// positions in the output at the end of the frame. With `refine_drop` a track outside
/// the object set whose alignment is refused against its match loses it (module docs).
/// Returns how many were refined and how many of the dropped matches were searched
/// corners (index ≥ `sc.n_real`), which no longer count as searched.
pub fn run(
    st: &TrackerState,
    sc: &mut Scratch,
    img: &GreyView,
    ext: &[[f64; 2]],
) -> (usize, usize) {
    sc.refined.clear();
    // the object set's window, and the wider one of a track outside it (the stored side)
    let (big, w) = st.cfg.refine_windows();
    if w == 0 {
        return (0, 0);
    }
    sc.refined.resize(ext.len(), [f64::NAN; 2]);
    let lam = st.cfg.refine_weight;
    let m2 = st.dims().refine;
    let s = &st.store;
    let drop = st.cfg.refine_drop;
    let affine = st.mode == crate::track::state::Mode::Affine;
    let (mut n, mut searched) = (0, 0);
    // the alignments in parallel (each reads the frame and its own track), taken in
    // track order
    use rayon::prelude::*;
    let mut out = std::mem::take(&mut sc.refine_out);
    {
        let track = &sc.assign.track;
        out.clear();
        out.par_extend(
            (0..s.len())
                .into_par_iter()
                .filter(|&i| track[i] >= 0)
                .map_init(Vec::new, |buf, i| {
                    let z = ext[track[i] as usize];
                    let ring = &s.lk[i * m2..(i + 1) * m2];
                    let wide = !s.admitted[i] && affine && has_wide(ring, big, w);
                    let wi = if wide { big } else { w };
                    (i, align_centre(img, ring, big, wi, z, buf))
                }),
        );
    }
    for &(i, ref res) in out.iter() {
        let j = sc.assign.track[i] as usize;
        let z = ext[j];
        match *res {
            Ok(p) => {
                sc.refined[j] = [z[0] + lam * (p[0] - z[0]), z[1] + lam * (p[1] - z[1])];
                n += 1;
            }
            Err(why) if drop && why.against_match() && !s.admitted[i] => {
                searched += usize::from(sc.assign.release(i) >= sc.n_real);
            }
            Err(_) => {}
        }
    }
    sc.refine_out = out;
    (n, searched)
}

/// Report every track still matched at the end of the frame (the structure kept its
/// match) at its refined position (`sc.refined`): the output only — the filters, the
/// structure, the gaze and the next frame's matching all used the detection. A rejected,
/// forced or new track is reported where it was detected.
pub fn report(st: &mut TrackerState, sc: &Scratch) {
    let s = &mut st.store;
    for (i, &j) in sc.assign.track.iter().enumerate() {
        if j < 0 || s.state[i] != TrackState::Matched {
            continue;
        }
        if let Some(&p) = sc.refined.get(j as usize) {
            if p[0].is_finite() {
                s.out[i] = p;
            }
        }
    }
}

/// Take the refinement template of every track observed this frame (matched, forced or
/// new) at its position; zeros where the window leaves the frame. The template has the
/// wider side (`Config::template_window`); where that window leaves the frame but the
/// object set's (`refine_window`) does not, the narrow window alone is kept, zeros around
/// it. With `refine_blend` b < 1 a matched track that has a template keeps a running mean
/// instead: template ← (1 − b) · template + b · window (the window is aligned to the
/// template, so JPEG's blocks and the sensor noise, which differ from frame to frame,
/// average out of it), the band around the narrow window the new window's unless both are
/// wide (so the narrow window's running mean is that of one window alone); a new or forced
/// track, or one without a template, takes the window. `buf`: work space.
pub fn capture(st: &mut TrackerState, img: &GreyView, buf: &mut Vec<f64>) {
    let (big, w) = st.cfg.refine_windows();
    if w == 0 {
        return;
    }
    let m2 = st.dims().refine;
    let (m, mn, o) = (big + 2, w + 2, (big - w) / 2);
    let b = st.cfg.refine_blend;
    let s = &mut st.store;
    buf.resize(m2 + mn * mn, 0.0);
    let (win, narrow) = buf.split_at_mut(m2);
    for i in 0..s.len() {
        if !matches!(
            s.state[i],
            TrackState::Matched | TrackState::Forced | TrackState::New
        ) {
            continue;
        }
        let p = s.out[i];
        let ring = &mut s.lk[i * m2..(i + 1) * m2];
        let wide = sample_window(img, p[0], p[1], big / 2 + 1, win);
        if !wide {
            if big == w || !sample_window(img, p[0], p[1], w / 2 + 1, narrow) {
                ring.fill(0.0);
                continue;
            }
            win.fill(0.0);
            for r in 0..mn {
                win[(r + o) * m + o..(r + o) * m + o + mn]
                    .copy_from_slice(&narrow[r * mn..(r + 1) * mn]);
            }
        }
        if b < 1.0 && s.state[i] == TrackState::Matched && has_template(ring) {
            // both windows wide: the band is blended too (read before the blend)
            let both_wide = wide && has_wide(ring, big, w);
            for (r, &v) in ring.iter_mut().zip(win.iter()) {
                *r = (1.0 - b) * *r + b * v;
            }
            if !both_wide {
                // the band around the narrow window: the new one's (zeros if narrow)
                for r in 0..m {
                    for c in 0..m {
                        if !in_centre(r, c, o, mn) {
                            ring[r * m + c] = win[r * m + c];
                        }
                    }
                }
            }
        } else {
            ring.copy_from_slice(win);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    /// A smooth blob-corner image: the alignment of a window shifted by a known sub-pixel
    /// amount recovers the shift.
    fn image(shift: [f64; 2]) -> Array2<f32> {
        Array2::from_shape_fn((40, 40), |(r, c)| {
            let (x, y) = (c as f64 - 20.0 - shift[0], r as f64 - 20.0 - shift[1]);
            let v = 100.0 + 80.0 / (1.0 + (-(x) * 0.8).exp()) * (1.0 / (1.0 + (-(y) * 0.8).exp()));
            v as f32
        })
    }

    #[test]
    fn align_recovers_a_sub_pixel_shift() {
        let (a, b) = (image([0.0, 0.0]), image([0.37, -0.21]));
        let (va, vb) = (GreyView::F32(a.view()), GreyView::F32(b.view()));
        let w = 9;
        let mut ring = vec![0.0; (w + 2) * (w + 2)];
        assert!(sample_window(&va, 20.0, 20.0, w / 2 + 1, &mut ring));
        let mut buf = Vec::new();
        let p = align(&vb, &ring, w, [20.0, 20.0], &mut buf).expect("converges");
        assert!(
            (p[0] - 20.37).abs() < 0.02 && (p[1] - 19.79).abs() < 0.02,
            "{p:?}"
        );
        // a zero template (none taken) is never used, and says nothing against the match
        let zero = vec![0.0; ring.len()];
        let why = align(&vb, &zero, w, [20.0, 20.0], &mut buf).unwrap_err();
        assert!(why == Refusal::Condition && !why.against_match());
        // a window that leaves the frame: no alignment, nothing against the match
        let why = align(&vb, &ring, w, [3.0, 20.0], &mut buf).unwrap_err();
        assert!(why == Refusal::Window && !why.against_match());
        // a window off the frame is no sample
        assert!(!sample_window(&va, 2.0, 20.0, w / 2 + 1, &mut ring));
    }

    #[test]
    fn the_centre_of_a_wider_template_aligns_as_the_narrow_template() {
        // the object set's window inside the wider template of a track outside it: the
        // same bits as a template of the narrow side taken at the same point, and the
        // wider window itself recovers the shift too
        let (a, b) = (image([0.0, 0.0]), image([0.37, -0.21]));
        let (va, vb) = (GreyView::F32(a.view()), GreyView::F32(b.view()));
        let (w, big) = (9, 15);
        let mut narrow = vec![0.0; (w + 2) * (w + 2)];
        let mut wide = vec![0.0; (big + 2) * (big + 2)];
        assert!(sample_window(&va, 20.0, 20.0, w / 2 + 1, &mut narrow));
        assert!(sample_window(&va, 20.0, 20.0, big / 2 + 1, &mut wide));
        let mut buf = Vec::new();
        let p = align(&vb, &narrow, w, [20.2, 19.9], &mut buf).expect("converges");
        let q = align_centre(&vb, &wide, big, w, [20.2, 19.9], &mut buf).expect("converges");
        assert_eq!(p, q);
        let r = align_centre(&vb, &wide, big, big, [20.2, 19.9], &mut buf).expect("converges");
        assert!(
            (r[0] - 20.37).abs() < 0.02 && (r[1] - 19.79).abs() < 0.02,
            "{r:?}"
        );
    }

    #[test]
    fn a_template_that_does_not_fit_the_frame_is_refused_against_the_match() {
        // the corner turned by half a turn: the template's window is not in the frame
        let a = image([0.0, 0.0]);
        let turned = Array2::from_shape_fn((40, 40), |(r, c)| a[[39 - r, 39 - c]]);
        let (va, vt) = (GreyView::F32(a.view()), GreyView::F32(turned.view()));
        let w = 9;
        let mut ring = vec![0.0; (w + 2) * (w + 2)];
        assert!(sample_window(&va, 20.0, 20.0, w / 2 + 1, &mut ring));
        let mut buf = Vec::new();
        let why = align(&vt, &ring, w, [19.5, 19.5], &mut buf).unwrap_err();
        assert!(why.against_match(), "{why:?}");
    }
}
