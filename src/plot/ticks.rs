//! Tick positions and labels: pure functions, so that the axes can be tested without drawing.

/// One tick of an axis: its value, whether it is a major tick (drawn longer, with a grid line),
/// and its label (`None`: an unlabelled tick).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Tick {
    pub value: f64,
    pub major: bool,
    pub label: Option<String>,
}

/// The smallest "nice" step (1, 2 or 5 times a power of ten) that is at least `raw` (> 0).
pub(crate) fn nice_step(raw: f64) -> f64 {
    let base = 10f64.powf(raw.log10().floor());
    let f = raw / base;
    let m = if f <= 1.0 + 1e-9 {
        1.0
    } else if f <= 2.0 + 1e-9 {
        2.0
    } else if f <= 5.0 + 1e-9 {
        5.0
    } else {
        10.0
    };
    m * base
}

/// Ticks of a linear axis over `[lo, hi]` (`lo < hi`, both finite): the multiples of a nice step
/// that lie in the range, at most about `max_ticks` of them and at least 2 (a finer step when
/// needed), all labelled with the decimals the step needs (`0.00, 0.01, ...`; `0, 5, 10`).
pub(crate) fn linear_ticks(lo: f64, hi: f64, max_ticks: usize) -> Vec<Tick> {
    let mut step = nice_step((hi - lo) / (max_ticks.max(2) - 1) as f64);
    loop {
        let first = (lo / step - 1e-9).ceil() as i64;
        let last = (hi / step + 1e-9).floor() as i64;
        if last - first >= 1 || step < (hi - lo) * 1e-6 {
            let decimals = if step >= 1.0 {
                0
            } else {
                (-(step.log10() + 1e-9).floor()) as usize
            };
            return (first..=last)
                .map(|k| {
                    let v = k as f64 * step;
                    let v = if v == 0.0 { 0.0 } else { v }; // no "-0.00"
                    Tick {
                        value: v,
                        major: true,
                        label: Some(format!("{v:.decimals$}")),
                    }
                })
                .collect();
        }
        step = finer_nice_step(step);
    }
}

/// The next nice step below `step` (10 -> 5 -> 2 -> 1 -> 0.5 ...).
fn finer_nice_step(step: f64) -> f64 {
    let base = 10f64.powf((step.log10() + 1e-9).floor());
    let m = (step / base).round();
    if m >= 5.0 {
        2.0 * base
    } else if m >= 2.0 {
        base
    } else {
        0.5 * base
    }
}

/// Ticks of an integer axis over `[lo, hi]`: multiples of 1, 2, 5, 10, 20, ... (never a
/// fraction), at most about `max_ticks` of them.
pub(crate) fn integer_ticks(lo: i64, hi: i64, max_ticks: usize) -> Vec<i64> {
    let span = (hi - lo).max(1) as f64;
    let step = (nice_step(span / (max_ticks.max(2) - 1) as f64).round() as i64).max(1);
    let first = lo.div_euclid(step) * step;
    let first = if first < lo { first + step } else { first };
    (0..)
        .map(|i| first + i * step)
        .take_while(|&v| v <= hi)
        .collect()
}

/// The decades `(lo, hi)` (powers of ten, `lo < hi`) that a log axis spans to show every value in
/// `[min, max]` (both positive and finite): the axis always starts and ends at a power of ten.
pub(crate) fn log_decades(min: f64, max: f64) -> (i32, i32) {
    let lo = (min.log10() + 1e-9).floor() as i32;
    let hi = (max.log10() - 1e-9).ceil() as i32;
    (lo, hi.max(lo + 1))
}

/// Ticks of a log axis from `10^lo` to `10^hi`: a labelled major tick at every power of ten
/// (every second, third, ... one labelled when there are more than 8 decades), minor ticks at
/// 2..9 times each power, labelled at 2 and 5 when the axis spans a single decade. Labels are
/// decimals (`0.001`, `1`, `100`) when every power is within 10^-4 .. 10^4, else `10⁻⁶`.
pub(crate) fn log_ticks(lo: i32, hi: i32) -> Vec<Tick> {
    let decades = (hi - lo).max(1);
    let every = (decades + 7) / 8;
    let plain = lo >= -4 && hi <= 4;
    let mut ticks = Vec::new();
    for k in lo..=hi {
        ticks.push(Tick {
            value: 10f64.powi(k),
            major: true,
            label: (k.rem_euclid(every) == 0).then(|| decade_label(1, k, plain)),
        });
        if k == hi {
            break;
        }
        for m in 2..=9u32 {
            ticks.push(Tick {
                value: f64::from(m) * 10f64.powi(k),
                major: false,
                label: (decades == 1 && (m == 2 || m == 5)).then(|| decade_label(m, k, plain)),
            });
        }
    }
    ticks
}

/// `m * 10^k` as a label: decimals when `plain`, else `10⁻⁶` / `2·10⁻⁶`.
fn decade_label(m: u32, k: i32, plain: bool) -> String {
    if plain {
        let decimals = (-k).max(0) as usize;
        return format!("{:.decimals$}", f64::from(m) * 10f64.powi(k));
    }
    let sup: String = k
        .to_string()
        .chars()
        .map(|c| match c {
            '-' => '⁻',
            '0' => '⁰',
            '1' => '¹',
            '2' => '²',
            '3' => '³',
            '4' => '⁴',
            '5' => '⁵',
            '6' => '⁶',
            '7' => '⁷',
            '8' => '⁸',
            _ => '⁹',
        })
        .collect();
    if m == 1 {
        format!("10{sup}")
    } else {
        format!("{m}·10{sup}")
    }
}

/// A nice length (1, 2 or 5 times a power of ten) of at most `max` (> 0), for a scale bar.
pub(crate) fn nice_length_below(max: f64) -> f64 {
    let base = 10f64.powf(max.log10().floor());
    let f = max / base;
    let m = if f >= 5.0 - 1e-9 {
        5.0
    } else if f >= 2.0 - 1e-9 {
        2.0
    } else {
        1.0
    };
    m * base
}

/// A length for a label: as few decimals as it needs (`10`, `2.5`, `0.05`).
pub(crate) fn format_length(v: f64) -> String {
    for d in 0..10 {
        let s = format!("{v:.d$}");
        if (s.parse::<f64>().unwrap_or(f64::NAN) - v).abs() <= 1e-9 * v.abs().max(1e-300) {
            return s;
        }
    }
    format!("{v}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(t: &[Tick]) -> Vec<&str> {
        t.iter().filter_map(|t| t.label.as_deref()).collect()
    }

    #[test]
    fn log_axis_has_labelled_ticks_at_powers_of_ten() {
        let (lo, hi) = log_decades(3.2e-4, 1.0);
        assert_eq!((lo, hi), (-4, 0));
        let t = log_ticks(lo, hi);
        let majors: Vec<f64> = t.iter().filter(|t| t.major).map(|t| t.value).collect();
        assert_eq!(majors, [1e-4, 1e-3, 1e-2, 1e-1, 1.0]);
        assert_eq!(labels(&t), ["0.0001", "0.001", "0.01", "0.1", "1"]);
        // minor ticks 2..9 in each of the 4 decades, unlabelled
        assert_eq!(t.iter().filter(|t| !t.major).count(), 32);
        // exact powers stay on their decade; one decade at least
        assert_eq!(log_decades(0.01, 1.0), (-2, 0));
        assert_eq!(log_decades(0.5, 0.5), (-1, 0));
    }

    #[test]
    fn log_axis_far_from_one_uses_superscripts_and_one_decade_labels_2_and_5() {
        let t = log_ticks(-7, -6);
        assert_eq!(labels(&t), ["10⁻⁷", "2·10⁻⁷", "5·10⁻⁷", "10⁻⁶"]);
        let t = log_ticks(-1, 0);
        assert_eq!(labels(&t), ["0.1", "0.2", "0.5", "1"]);
        // 20 decades: every third power labelled
        let t = log_ticks(-20, 0);
        assert_eq!(labels(&t).len(), 7);
    }

    #[test]
    fn iteration_ticks_are_integers() {
        assert_eq!(integer_ticks(0, 16, 12), [0, 2, 4, 6, 8, 10, 12, 14, 16]);
        assert_eq!(integer_ticks(1, 10, 12), (1..=10).collect::<Vec<_>>());
        assert_eq!(integer_ticks(0, 1, 12), [0, 1]);
        assert_eq!(integer_ticks(3, 3, 12), [3]);
        assert_eq!(
            integer_ticks(1, 95, 12),
            [10, 20, 30, 40, 50, 60, 70, 80, 90]
        );
    }

    #[test]
    fn linear_ticks_have_the_decimals_of_their_step() {
        let t = linear_ticks(0.0, 0.04, 6);
        assert_eq!(labels(&t), ["0.00", "0.01", "0.02", "0.03", "0.04"]);
        let t = linear_ticks(-0.2, 1.0, 6);
        assert_eq!(labels(&t), ["0.0", "0.5", "1.0"]);
        // a short bar over an awkward range still gets two labelled ticks
        let t = linear_ticks(0.51, 0.99, 3);
        assert_eq!(labels(&t), ["0.6", "0.8"]);
        let t = linear_ticks(-3e-7, 4e-7, 8);
        assert_eq!(labels(&t)[0], "-0.0000003");
    }

    #[test]
    fn scale_bar_lengths_are_nice() {
        assert_eq!(nice_length_below(16.0), 10.0);
        assert_eq!(nice_length_below(0.3), 0.2);
        assert_eq!(nice_length_below(50.0), 50.0);
        assert_eq!(format_length(10.0), "10");
        assert_eq!(format_length(0.05), "0.05");
    }
}
