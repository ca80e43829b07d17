//! Where things go on a figure: the panel grid, data ranges, the legend's
//! corner, text that fits, tick labels.

use plotters::prelude::SeriesLabelPosition;

use super::figure::{Panel, Style};
use super::glyph;

/// Rows x columns for `n` panels of time series (wide panels first).
pub fn grid_for(n: usize) -> (usize, usize) {
    match n {
        0 | 1 => (1, 1),
        2 | 3 => (n, 1),
        4 => (2, 2),
        5 | 6 => (3, 2),
        _ => {
            let cols = 3;
            (n.div_ceil(cols), cols)
        }
    }
}

pub(super) fn finite_range(vals: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    // Beyond 1e150 a span would overflow: such values are off the chart.
    for v in vals.filter(|v| v.is_finite() && v.abs() <= 1e150) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    (lo <= hi).then_some((lo, hi))
}

pub(super) fn padded(r: Option<(f64, f64)>, frac: f64) -> (f64, f64) {
    let (lo, hi) = r.unwrap_or((0.0, 1.0));
    if hi - lo < 1e-12 * (1.0 + lo.abs().max(hi.abs())) {
        let d = if lo.abs() > 1e-12 {
            lo.abs() * 0.1
        } else {
            1.0
        };
        return (lo - d, hi + d);
    }
    let p = (hi - lo) * frac;
    (lo - p, hi + p)
}

pub(super) fn panel_ranges(p: &Panel) -> ((f64, f64), (f64, f64)) {
    let data = |f: fn(&(f64, f64)) -> f64, vlines_too: bool| {
        finite_range(
            p.series
                .iter()
                .filter(|s| vlines_too || s.style != Style::VLine)
                .flat_map(move |s| {
                    let extra = match s.style {
                        Style::Bars { width } => width / 2.0,
                        _ => 0.0,
                    };
                    s.points.iter().flat_map(move |pt| {
                        let v = f(pt);
                        [v - extra, v + extra]
                    })
                }),
        )
    };
    let xr = p
        .x_range
        .unwrap_or_else(|| padded(data(|q| q.0, true), 0.02));
    let yr = p.y_range.unwrap_or_else(|| {
        let r = finite_range(
            p.series
                .iter()
                .filter(|s| s.style != Style::VLine)
                .flat_map(|s| {
                    let bars = matches!(s.style, Style::Bars { .. });
                    s.points
                        .iter()
                        .map(|q| q.1)
                        .chain(bars.then_some(0.0))
                        .collect::<Vec<_>>()
                }),
        );
        padded(r, 0.06)
    });
    (xr, yr)
}

/// The legend corner with the fewest data points under it, and how many;
/// `w`, `h`: the legend's size as fractions of the plotting area.
pub(super) fn best_corner(
    p: &Panel,
    xr: (f64, f64),
    yr: (f64, f64),
    w: f64,
    h: f64,
) -> (SeriesLabelPosition, usize) {
    let corners = [
        (SeriesLabelPosition::UpperRight, 1.0 - w, 1.0, 1.0 - h, 1.0),
        (SeriesLabelPosition::UpperLeft, 0.0, w, 1.0 - h, 1.0),
        (SeriesLabelPosition::LowerRight, 1.0 - w, 1.0, 0.0, h),
        (SeriesLabelPosition::LowerLeft, 0.0, w, 0.0, h),
    ];
    let mut best = (SeriesLabelPosition::UpperRight, usize::MAX);
    for (pos, x0, x1, y0, y1) in corners {
        let mut n = 0;
        for s in p.series.iter().filter(|s| s.style != Style::VLine) {
            // Lines cover the space between their points too: sample them.
            let pts = &s.points;
            for (i, &(x, y)) in pts.iter().enumerate() {
                let mut check = |x: f64, y: f64| {
                    let fx = (x - xr.0) / (xr.1 - xr.0);
                    let fy = (y - yr.0) / (yr.1 - yr.0);
                    if fx >= x0 - 0.02 && fx <= x1 + 0.02 && fy >= y0 - 0.03 && fy <= y1 + 0.03 {
                        n += 1;
                    }
                };
                check(x, y);
                if let (Style::Line { .. }, Some(&(x2, y2))) = (s.style, pts.get(i + 1)) {
                    for t in [0.25, 0.5, 0.75] {
                        check(x + t * (x2 - x), y + t * (y2 - y));
                    }
                }
            }
        }
        if n < best.1 {
            best = (pos, n);
        }
    }
    best
}

/// The largest font size in [min, max] at which `text` is at most `width` wide.
pub(super) fn fit_size(text: &str, width: f64, max: f64, min: f64, bold: bool) -> f64 {
    let mut size = max;
    while size > min && glyph::text_width(text, size, bold) > width {
        size -= 1.0;
    }
    size
}

/// Splits `text` at "; " into at most three lines that fit `width`, then
/// shrinks the font until every line fits.
pub(super) fn wrap(text: &str, width: f64, max: f64, min: f64) -> (Vec<String>, f64) {
    let fits = |t: &str, size: f64| glyph::text_width(t, size, false) <= width;
    if fits(text, max) {
        return (vec![text.to_string()], max);
    }
    let parts: Vec<&str> = text.split("; ").collect();
    let mut lines: Vec<String> = Vec::new();
    for p in parts {
        match lines.last_mut() {
            Some(l) if fits(&format!("{l}; {p}"), max - 1.0) => {
                l.push_str("; ");
                l.push_str(p);
            }
            _ => lines.push(p.to_string()),
        }
    }
    while lines.len() > 3 {
        let last = lines.pop().unwrap_or_default();
        if let Some(l) = lines.last_mut() {
            l.push_str("; ");
            l.push_str(&last);
        }
    }
    let mut size = max - 1.0;
    while size > min && !lines.iter().all(|l| fits(l, size)) {
        size -= 1.0;
    }
    (lines, size)
}

/// Tick labels with as many decimals as the range needs, and no "-0".
pub(super) fn tick_formatter((lo, hi): (f64, f64), integer: bool) -> impl Fn(&f64) -> String {
    let step = ((hi - lo) / 8.0).abs().max(1e-300);
    let dec = (-step.log10()).ceil().clamp(0.0, 8.0) as usize;
    move |v: &f64| {
        if integer {
            let r = v.round();
            return if (v - r).abs() < 1e-9 {
                format!("{}", r as i64)
            } else {
                String::new()
            };
        }
        let t = format!("{:.*}", dec, v);
        if t.trim_start_matches('-')
            .chars()
            .all(|c| c == '0' || c == '.')
        {
            t.trim_start_matches('-').to_string()
        } else {
            t
        }
    }
}

pub(super) fn split_finite(pts: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut cur = Vec::new();
    for &(x, y) in pts {
        if x.is_finite() && y.is_finite() {
            cur.push((x, y));
        } else if !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}
