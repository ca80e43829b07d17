//! Figures as data: a [`Figure`] is panels of series, described before
//! anything is drawn, so the PNG and the SVG show the same thing; and the
//! pieces every figure family builds from.

use plotters::style::{RGBColor, BLACK};

use super::data::RunData;

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Style {
    /// A polyline; broken at non-finite values.
    Line { width: u32, dashed: bool },
    /// Markers: filled circles, or crosses.
    Points { size: u32, cross: bool },
    /// A short vertical tick of half-height `half` (y units) at each point.
    Ticks { half: f64 },
    /// A bar from 0 to y of width `width` (x units).
    Bars { width: f64 },
    /// A dashed vertical line across the panel at each point's x.
    VLine,
}

#[derive(Debug, Clone)]
pub struct Series {
    pub label: Option<String>,
    pub color: RGBColor,
    pub style: Style,
    pub points: Vec<(f64, f64)>,
}

#[derive(Debug, Clone, Default)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub x_range: Option<(f64, f64)>,
    pub y_range: Option<(f64, f64)>,
    /// Names of the integer y positions 0, 1, ... (a raster).
    pub y_names: Option<Vec<String>>,
    /// Label only integer ticks (counts, delays in steps).
    pub integer_ticks: (bool, bool),
}

#[derive(Debug, Clone)]
pub struct Figure {
    /// File name without extension, e.g. "fig04_faults".
    pub file: String,
    pub title: String,
    pub subtitle: String,
    /// One line saying what the figure shows (report.md).
    pub caption: String,
    pub panels: Vec<Panel>,
    pub grid: (usize, usize),
    /// One legend for the whole figure (right column) instead of one per panel.
    pub shared_legend: bool,
}

const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(127, 127, 127),
];
pub(super) const ONSET_GRAY: RGBColor = RGBColor(150, 150, 150);
pub(super) const ESTIMATE_RED: RGBColor = RGBColor(214, 39, 40);

/// Black for the leader, the palette for followers.
pub fn agent_color(agent: usize) -> RGBColor {
    if agent == 0 {
        BLACK
    } else {
        PALETTE[(agent - 1) % PALETTE.len()]
    }
}

pub(super) fn line(
    label: Option<String>,
    color: RGBColor,
    width: u32,
    dashed: bool,
    pts: Vec<(f64, f64)>,
) -> Series {
    Series {
        label,
        color,
        style: Style::Line { width, dashed },
        points: pts,
    }
}

pub(super) fn xy(steps: &[f64], v: &[f64]) -> Vec<(f64, f64)> {
    steps.iter().copied().zip(v.iter().copied()).collect()
}

/// Dashed vertical lines at the fault onsets (one legend entry).
pub(super) fn onset_series(run: &RunData) -> Option<Series> {
    let on = run.onsets();
    if on.is_empty() {
        return None;
    }
    let ks: Vec<String> = on.iter().map(|k| k.to_string()).collect();
    Some(Series {
        label: Some(format!("fault onset (k = {})", ks.join(", "))),
        color: ONSET_GRAY,
        style: Style::VLine,
        points: on.iter().map(|&k| (k as f64, 0.0)).collect(),
    })
}

pub(super) fn fig_no(file: &str) -> String {
    file.strip_prefix("fig")
        .and_then(|r| r.get(..2))
        .and_then(|d| d.parse::<u32>().ok())
        .map_or(String::new(), |d| format!("Fig. {d}: "))
}

pub(super) fn x_span(run: &RunData) -> (f64, f64) {
    let a = run.steps.first().copied().unwrap_or(0.0);
    let b = run.steps.last().copied().unwrap_or(1.0);
    (a, if b > a { b } else { a + 1.0 })
}
