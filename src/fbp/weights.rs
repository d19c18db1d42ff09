//! Angular quadrature and redundancy (Parker) weights.
//!
//! A measurement is `(theta, gamma)`: the view's source angle and the ray's angle from the
//! central ray, counter-clockwise. The same line is measured again at
//! `(theta + pi + 2 gamma, -gamma)` (its conjugate). The redundancy weights make every line
//! count once: a line measured `k` times gets weights summing to 1.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// A gap between neighbouring source angles wider than this many mean steps (`2 pi / n_views`)
/// is a missing wedge: the views cover less than a turn.
pub(crate) const WEDGE_GAP_STEPS: f64 = 3.0;

/// How the views sit on the circle.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Coverage {
    /// Angular quadrature weight of each view (radians), in acquisition order; they sum to the
    /// covered arc.
    pub(crate) quadrature: Vec<f64>,
    /// Position of each view along the covered arc, from its first view (radians, in `[0, span]`).
    pub(crate) position: Vec<f64>,
    /// The covered arc: `2 pi` for a full turn, else `2 pi` minus the missing wedge.
    pub(crate) span: f64,
    /// Whether the largest gap is a missing wedge ([`WEDGE_GAP_STEPS`]).
    pub(crate) has_wedge: bool,
}

/// The views' coverage of the circle. With `exclude_wedge` (or when the largest gap is a wedge)
/// the largest gap is left out: the arc runs from the view after it to the view before it, and
/// the quadrature is the trapezoid rule on that arc; otherwise each view gets half the gaps to
/// its two neighbours on the circle (the periodic trapezoid rule, which sums to `2 pi`).
///
/// Needs at least two views (checked by the caller).
pub(crate) fn coverage(angles: &[f64], exclude_wedge: bool) -> Coverage {
    let n = angles.len();
    let wrapped: Vec<f64> = angles.iter().map(|a| a.rem_euclid(TAU)).collect();
    let mut order: Vec<usize> = (0..n).collect();
    // total order on finite values; ties broken by acquisition order (stable sort)
    order.sort_by(|&i, &j| wrapped[i].total_cmp(&wrapped[j]));
    // gap[k]: from sorted view k to sorted view k + 1 (the last one wraps round)
    let gap: Vec<f64> = (0..n)
        .map(|k| {
            let next = if k + 1 < n {
                wrapped[order[k + 1]]
            } else {
                wrapped[order[0]] + TAU
            };
            next - wrapped[order[k]]
        })
        .collect();
    let (widest, &largest) = gap
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .expect("at least two views");
    let has_wedge = largest > WEDGE_GAP_STEPS * TAU / n as f64;
    let cut = exclude_wedge || has_wedge;
    let mut quadrature = vec![0.0; n];
    let mut position = vec![0.0; n];
    let cell = |k: usize| if cut && k == widest { 0.0 } else { gap[k] };
    for k in 0..n {
        let before = cell((k + n - 1) % n);
        quadrature[order[k]] = 0.5 * (before + cell(k));
    }
    let span = if cut { TAU - largest } else { TAU };
    // the arc starts at the view after the widest gap
    let first = wrapped[order[(widest + 1) % n]];
    for (p, &w) in position.iter_mut().zip(&wrapped) {
        *p = (w - first).rem_euclid(TAU).min(span);
    }
    Coverage {
        quadrature,
        position,
        span,
        has_wedge,
    }
}

/// Smooth step: 0 below 0, `sin^2(pi u / 2)` on `[0, 1]`, 1 above.
fn smooth_step(u: f64) -> f64 {
    let s = (FRAC_PI_2 * u.clamp(0.0, 1.0)).sin();
    s * s
}

/// Linear interpolation of the source distance along the arc: `positions` sorted, one distance
/// each; constant beyond the ends.
pub(crate) fn interpolate(positions: &[f64], distances: &[f64], p: f64) -> f64 {
    let k = positions.partition_point(|&q| q <= p);
    if k == 0 {
        return distances[0];
    }
    if k == positions.len() {
        return distances[k - 1];
    }
    let (p0, p1) = (positions[k - 1], positions[k]);
    if p1 > p0 {
        let f = (p - p0) / (p1 - p0);
        distances[k - 1] + f * (distances[k] - distances[k - 1])
    } else {
        distances[k]
    }
}

/// The redundancy weight of the measurement at arc position `p` with ray angle `gamma` from a
/// source at distance `r`, on an arc of length `span < 2 pi`, with a taper of at most `taper`
/// radians; `r_at(q)` is the source distance at arc position `q`.
///
/// Generalised Parker weights: the line is measured at `p` and, if it lies on the arc, at its
/// conjugate, the other source on the line: `q = p + pi + gamma - gamma'` (mod `2 pi`) with
/// `r_at(q) sin(gamma') = -r sin(gamma)` (for one distance, `q = p + pi + 2 gamma`,
/// `gamma' = -gamma`; with per-view distances `q` is found by a few fixed-point steps). Each
/// measurement `x` gets `b(x) / (b(p) + b(q))` with `b(x) = S(x / T) S((span - x) / T)`, a smooth
/// taper to zero at both ends of the arc, and `T = min(e, taper)` where `e = span - |q - p|` is
/// the line's excess (the room its two measurements leave). For the minimal short scan
/// (`span = pi + fan`) with `T = e` this is Parker's (1982) weighting; on longer arcs the taper
/// stays `taper` wide, so most of the arc gets 1/2, as a full turn does. A line measured once
/// gets 1.
pub(crate) fn parker(
    p: f64,
    gamma: f64,
    r: f64,
    r_at: impl Fn(f64) -> f64,
    span: f64,
    taper: f64,
) -> f64 {
    let offset = r * gamma.sin(); // signed distance of the line from the centre
    let mut conj = (p + PI + 2.0 * gamma).rem_euclid(TAU);
    for _ in 0..4 {
        let g2 = -(offset / r_at(conj.min(span))).clamp(-1.0, 1.0).asin();
        conj = (p + PI + gamma - g2).rem_euclid(TAU);
    }
    if conj > span {
        return 1.0;
    }
    let e = span - (conj - p).abs();
    let t = e.min(taper).max(1e-12);
    let b = |x: f64| smooth_step(x / t) * smooth_step((span - x) / t);
    let (bp, bq) = (b(p), b(conj));
    if bp + bq > 0.0 {
        bp / (bp + bq)
    } else {
        0.5 // the one line with no room at all (e = 0): both ends of the arc
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_turn_quadrature_sums_to_two_pi() {
        let angles: Vec<f64> = (0..360)
            .map(|i| (i as f64 + 0.3 * (i as f64).sin()).to_radians())
            .collect();
        let c = coverage(&angles, false);
        assert!(!c.has_wedge);
        assert!((c.quadrature.iter().sum::<f64>() - TAU).abs() < 1e-12);
        assert_eq!(c.span, TAU);
        // a view's weight is half its two gaps
        let w1 = 0.5 * (angles[2] - angles[0]);
        assert!((c.quadrature[1] - w1).abs() < 1e-14);
    }

    #[test]
    fn short_scan_is_a_trapezoid_on_the_arc() {
        // 200 degrees, acquisition order reversed and starting at 300 degrees (wraps past 0)
        let angles: Vec<f64> = (0..=200)
            .rev()
            .map(|i| ((300 + i) as f64).to_radians())
            .collect();
        let c = coverage(&angles, false);
        assert!(c.has_wedge);
        assert!((c.span - 200f64.to_radians()).abs() < 1e-12);
        assert!((c.quadrature.iter().sum::<f64>() - c.span).abs() < 1e-12);
        // the last acquired view (300 degrees) is the start of the arc, with half a step
        assert!(c.position[200].abs() < 1e-12);
        assert!((c.quadrature[200] - 0.5f64.to_radians()).abs() < 1e-12);
        assert!((c.position[0] - c.span).abs() < 1e-12);
    }

    #[test]
    fn parker_weights_of_a_line_sum_to_one() {
        let fan = 0.5;
        for span in [PI + fan, PI + fan + 0.3, 1.9 * PI] {
            for k in 0..400 {
                let p = span * (k as f64 + 0.5) / 400.0;
                for g in [-0.25, -0.1, 0.0, 0.07, 0.25] {
                    let w = parker(p, g, 1.0, |_| 1.0, span, fan);
                    assert!((0.0..=1.0).contains(&w));
                    let q = (p + PI + 2.0 * g).rem_euclid(TAU);
                    let total = if q <= span {
                        w + parker(q, -g, 1.0, |_| 1.0, span, fan)
                    } else {
                        w
                    };
                    // a line measured once has weight 1 on its own
                    assert!(
                        (total - 1.0).abs() < 1e-12,
                        "span {span} p {p} g {g}: {total}"
                    );
                }
            }
        }
        // the middle of a long arc: both measurements well inside, 1/2 each
        assert!((parker(0.5 * PI, 0.0, 1.0, |_| 1.0, 1.9 * PI, fan) - 0.5).abs() < 1e-12);
        // the first measurement of the arc counts nothing; its conjugate everything
        assert!(parker(0.0, 0.1, 1.0, |_| 1.0, PI + fan, fan) < 1e-12);
    }

    #[test]
    fn parker_weights_with_varying_distance_follow_the_line() {
        // source distance growing along the arc: the conjugate of (p, gamma) is the other
        // source on the same line, and the two weights still sum to 1
        let (span, fan) = (PI + 0.8, 0.5);
        let r_at = |q: f64| 10.0 * (1.0 + 0.1 * q / span);
        for k in 0..50 {
            let p = span * (k as f64 + 0.5) / 50.0;
            for g in [-0.2, 0.05, 0.2] {
                let r = r_at(p);
                let w = parker(p, g, r, r_at, span, fan);
                let offset = r * f64::sin(g);
                // find the conjugate independently, by bisection on the line's offset
                let mut q = (p + PI + 2.0 * g).rem_euclid(TAU);
                for _ in 0..50 {
                    let g2 = -(offset / r_at(q.min(span))).asin();
                    q = (p + PI + g - g2).rem_euclid(TAU);
                }
                if q > span {
                    assert_eq!(w, 1.0);
                    continue;
                }
                let g2 = -(offset / r_at(q)).asin();
                // same line: same direction (theta + gamma - pi/2 turned by pi) and offset
                assert!(
                    ((q + g2) - (p + g + PI)).rem_euclid(TAU) < 1e-9
                        || ((q + g2) - (p + g + PI)).rem_euclid(TAU) > TAU - 1e-9
                );
                assert!((r_at(q) * g2.sin() + offset).abs() < 1e-9);
                let w2 = parker(q, g2, r_at(q), r_at, span, fan);
                assert!((w + w2 - 1.0).abs() < 1e-6, "p {p} g {g}: {w} + {w2}");
            }
        }
    }

    #[test]
    fn distance_interpolation() {
        let (p, d) = ([0.0, 1.0, 3.0], [2.0, 4.0, 0.0]);
        assert_eq!(interpolate(&p, &d, -1.0), 2.0);
        assert_eq!(interpolate(&p, &d, 0.5), 3.0);
        assert_eq!(interpolate(&p, &d, 2.0), 2.0);
        assert_eq!(interpolate(&p, &d, 9.0), 0.0);
    }
}
