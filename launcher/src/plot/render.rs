//! Drawing a [`Figure`] with plotters: every panel, the shared legend,
//! the PNG (text through [`GlyphText`]) and the SVG.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::chart::SeriesAnno;
use plotters::coord::cartesian::Cartesian2d;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters_backend::DrawingErrorKind;

use super::figure::{Figure, Panel, Series, Style};
use super::glyph::{self, GlyphText};
use super::layout::{best_corner, fit_size, panel_ranges, split_finite, tick_formatter, wrap};
use super::PlotError;

static FONTS: Once = Once::new();

fn register_fonts() {
    FONTS.call_once(|| {
        for (style, bytes) in [
            (FontStyle::Normal, dejavu::sans::regular()),
            (FontStyle::Bold, dejavu::sans::bold()),
            (FontStyle::Oblique, dejavu::sans::oblique()),
            (FontStyle::Italic, dejavu::sans::oblique()),
        ] {
            // The embedded font is valid; a failure would only lose text.
            let _ = plotters::style::register_font("sans-serif", style, bytes);
        }
    });
}

const FONT: &str = "sans-serif";

fn s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

fn s_<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

/// plotters' chart of a panel: f64 on both axes.
type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    p: &Panel,
    legend: bool,
) -> Result<(), String> {
    let (xr, mut yr) = panel_ranges(p);
    let y_area = if p.y_names.is_some() { 100 } else { 72 };
    let (aw, ah) = area.dim_in_pixel();
    let legend = legend && p.series.iter().any(|s| s.label.is_some());
    let corner = if legend {
        legend_corner(p, (aw, ah), y_area, xr, &mut yr)
    } else {
        SeriesLabelPosition::UpperRight
    };
    let csize = fit_size(&p.title, aw as f64 - 12.0, 15.0, 10.0, false);
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, (FONT, csize))
        .margin(6)
        .margin_right(16)
        .x_label_area_size(42)
        .y_label_area_size(y_area)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
        .map_err(s)?;
    draw_mesh(&mut chart, p, xr, yr)?;
    for ser in &p.series {
        draw_series(&mut chart, ser, xr, yr, legend)?;
    }
    if legend {
        chart
            .configure_series_labels()
            .position(corner)
            .background_style(WHITE.mix(0.88))
            .border_style(RGBColor(170, 170, 170))
            .label_font((FONT, 13))
            .margin(8)
            .legend_area_size(34)
            .draw()
            .map_err(s)?;
    }
    Ok(())
}

/// Where the legend goes in an area of `(aw, ah)` pixels: a free corner,
/// or headroom made above the data (`yr` raised).
fn legend_corner(
    p: &Panel,
    (aw, ah): (u32, u32),
    y_area: u32,
    xr: (f64, f64),
    yr: &mut (f64, f64),
) -> SeriesLabelPosition {
    let labels: Vec<&String> = p.series.iter().filter_map(|s| s.label.as_ref()).collect();
    let plot_w = (aw as f64 - y_area as f64 - 22.0).max(50.0);
    let plot_h = (ah as f64 - 80.0).max(50.0);
    let text_w = labels
        .iter()
        .map(|l| glyph::text_width(l, 13.0, false))
        .fold(0.0, f64::max);
    let w = ((text_w + 60.0) / plot_w).min(1.0);
    let h = ((labels.len() as f64 * 19.0 + 22.0) / plot_h).min(0.8);
    let (pos, n) = best_corner(p, xr, *yr, w, h);
    if n > 0 && p.y_range.is_none() {
        yr.1 = yr.0 + (yr.1 - yr.0) / (1.0 - h);
        return SeriesLabelPosition::UpperRight;
    }
    pos
}

/// The grid, the axis labels and the tick labels (names for a raster).
fn draw_mesh<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    p: &Panel,
    xr: (f64, f64),
    yr: (f64, f64),
) -> Result<(), String> {
    // Steps are integers.
    let x_fmt = tick_formatter(xr, p.integer_ticks.0 || p.x_label == "step k");
    let y_fmt = tick_formatter(yr, p.integer_ticks.1);
    let names = p.y_names.clone().unwrap_or_default();
    let name_fmt = move |v: &f64| -> String {
        let r = v.round();
        if (v - r).abs() < 1e-6 && r >= 0.0 && (r as usize) < names.len() {
            names[r as usize].clone()
        } else {
            String::new()
        }
    };
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(&p.x_label)
        .y_desc(&p.y_label)
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .bold_line_style(RGBColor(215, 215, 215))
        .light_line_style(RGBColor(243, 243, 243))
        .max_light_lines(1)
        .x_labels(10)
        .x_label_formatter(&x_fmt);
    if p.y_names.is_none() {
        mesh.y_label_formatter(&y_fmt);
    }
    if let Some(n) = &p.y_names {
        mesh.y_label_formatter(&name_fmt)
            .y_labels(2 * n.len() + 1)
            .disable_y_mesh();
    }
    mesh.draw().map_err(s)
}

/// One series in its style; its first element carries the legend entry.
fn draw_series<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    ser: &Series,
    xr: (f64, f64),
    yr: (f64, f64),
    legend: bool,
) -> Result<(), String> {
    let c = ser.color;
    let mut first = true;
    let annotate = |anno: &mut SeriesAnno<DB>, first: &mut bool| {
        if let (true, Some(l)) = (*first && legend, &ser.label) {
            let sc = ser.clone();
            anno.label(l.clone()).legend(move |(x, y)| LegendGlyph {
                series: sc.clone(),
                at: (x, y),
            });
        }
        *first = false;
    };
    match ser.style {
        Style::Line { width, dashed } => {
            for seg in split_finite(&ser.points) {
                let st = c.stroke_width(width);
                let anno = if dashed {
                    chart.draw_series(DashedLineSeries::new(seg, 9, 5, st))
                } else {
                    chart.draw_series(LineSeries::new(seg, st))
                }
                .map_err(s)?;
                annotate(anno, &mut first);
            }
        }
        Style::Points { size, cross } => {
            let pts = split_finite(&ser.points).concat();
            let anno = if cross {
                chart.draw_series(
                    pts.iter()
                        .map(|&q| Cross::new(q, size as i32, c.stroke_width(2)).into_dyn()),
                )
            } else {
                chart.draw_series(
                    pts.iter()
                        .map(|&q| Circle::new(q, size, c.filled()).into_dyn()),
                )
            }
            .map_err(s)?;
            annotate(anno, &mut first);
        }
        Style::Ticks { half } => {
            let anno = chart
                .draw_series(ser.points.iter().map(|&(x, y)| {
                    PathElement::new(vec![(x, y - half), (x, y + half)], c.stroke_width(2))
                }))
                .map_err(s)?;
            annotate(anno, &mut first);
        }
        Style::Bars { width } => {
            let anno = chart
                .draw_series(ser.points.iter().map(|&(x, y)| {
                    Rectangle::new(
                        [(x - width / 2.0, 0.0), (x + width / 2.0, y)],
                        c.mix(0.85).filled(),
                    )
                }))
                .map_err(s)?;
            annotate(anno, &mut first);
        }
        Style::VLine => {
            for &(x, _) in &ser.points {
                if x < xr.0 || x > xr.1 {
                    continue;
                }
                let anno = chart
                    .draw_series(DashedLineSeries::new(
                        vec![(x, yr.0), (x, yr.1)],
                        6,
                        4,
                        c.stroke_width(1),
                    ))
                    .map_err(s)?;
                annotate(anno, &mut first);
            }
        }
    }
    Ok(())
}

/// A legend glyph drawn like the series (an element for plotters' legend).
struct LegendGlyph {
    series: Series,
    at: (i32, i32),
}

impl<'a> plotters::element::PointCollection<'a, (i32, i32)> for &'a LegendGlyph {
    type Point = &'a (i32, i32);
    type IntoIter = std::iter::Once<&'a (i32, i32)>;
    fn point_iter(self) -> Self::IntoIter {
        std::iter::once(&self.at)
    }
}

impl<DB: DrawingBackend> plotters::element::Drawable<DB> for LegendGlyph {
    fn draw<I: Iterator<Item = (i32, i32)>>(
        &self,
        mut pos: I,
        backend: &mut DB,
        _: (u32, u32),
    ) -> Result<(), DrawingErrorKind<DB::ErrorType>> {
        let (x, y) = pos.next().unwrap_or(self.at);
        let c = self.series.color;
        let seg = |b: &mut DB, a: (i32, i32), z: (i32, i32), w: u32| {
            b.draw_line(a, z, &c.stroke_width(w))
        };
        match self.series.style {
            Style::Line { width, dashed } => {
                if dashed {
                    for i in 0..3 {
                        seg(backend, (x + i * 10, y), (x + i * 10 + 6, y), width)?;
                    }
                } else {
                    seg(backend, (x, y), (x + 26, y), width)?;
                }
            }
            Style::Points { size, cross } => {
                let r = size as i32 + 2;
                if cross {
                    seg(backend, (x + 13 - r, y - r), (x + 13 + r, y + r), 2)?;
                    seg(backend, (x + 13 - r, y + r), (x + 13 + r, y - r), 2)?;
                } else {
                    backend.draw_circle((x + 13, y), r as u32, &c.filled(), true)?;
                }
            }
            Style::Ticks { .. } => {
                for i in 0..4 {
                    seg(backend, (x + 4 + i * 6, y - 6), (x + 4 + i * 6, y + 6), 2)?;
                }
            }
            Style::Bars { .. } => {
                backend.draw_rect((x + 6, y - 6), (x + 20, y + 6), &c.filled(), true)?;
            }
            Style::VLine => {
                for i in 0..3 {
                    seg(backend, (x + 13, y - 8 + i * 6), (x + 13, y - 5 + i * 6), 2)?;
                }
            }
        }
        Ok(())
    }
}

/// Draws `fig` on `root`.
fn draw_figure<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(s)?;
    let (w, _) = root.dim_in_pixel();
    let max_w = w as f64 - 24.0;
    let tsize = fit_size(&fig.title, max_w, 24.0, 16.0, true);
    let title = TextStyle::from((FONT, tsize).into_font().style(FontStyle::Bold))
        .pos(Pos::new(HPos::Center, VPos::Top));
    root.draw_text(&fig.title, &title, (w as i32 / 2, 8))
        .map_err(s)?;
    let (lines, ssize) = wrap(&fig.subtitle, max_w, 14.0, 11.0);
    let sub = TextStyle::from((FONT, ssize).into_font())
        .color(&RGBColor(70, 70, 70))
        .pos(Pos::new(HPos::Center, VPos::Top));
    let line_h = (ssize * 1.3).ceil() as i32;
    for (i, l) in lines.iter().enumerate() {
        root.draw_text(l, &sub, (w as i32 / 2, 40 + i as i32 * line_h))
            .map_err(s)?;
    }
    let (_, body) = root.split_vertically(46 + line_h * lines.len() as i32);
    let body = if fig.shared_legend {
        // Unique labels, in order of first appearance.
        let mut seen = BTreeSet::new();
        let entries: Vec<&Series> = fig
            .panels
            .iter()
            .flat_map(|p| &p.series)
            .filter(|s| s.label.as_ref().is_some_and(|l| seen.insert(l.clone())))
            .collect();
        let mut entries = entries;
        // The leader first (it is drawn last, on top).
        entries.sort_by_key(|s| s.label.as_deref() != Some("leader"));
        let longest = entries
            .iter()
            .filter_map(|s| s.label.as_ref())
            .map(|l| l.chars().count())
            .max()
            .unwrap_or(0);
        let lw = (longest as u32 * 8 + 56).clamp(150, (w / 3).max(150));
        let (plots, legend) = body.split_horizontally(w.saturating_sub(lw));
        let font = TextStyle::from((FONT, 13).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
        let y0 = 40;
        let step = 22;
        let h = step * entries.len() as i32 + 14;
        legend
            .draw(&Rectangle::new(
                [(2, y0 - 14), (lw as i32 - 8, y0 - 14 + h)],
                RGBColor(170, 170, 170).stroke_width(1),
            ))
            .map_err(s_)?;
        for (i, e) in entries.iter().enumerate() {
            let y = y0 + i as i32 * step;
            legend
                .draw(&LegendGlyph {
                    series: (*e).clone(),
                    at: (10, y),
                })
                .map_err(s_)?;
            legend
                .draw_text(e.label.as_deref().unwrap_or(""), &font, (44, y))
                .map_err(s)?;
        }
        plots
    } else {
        body
    };
    let areas = body.split_evenly(fig.grid);
    for (p, area) in fig.panels.iter().zip(areas.iter()) {
        draw_panel(area, p, !fig.shared_legend)?;
    }
    root.present().map_err(s)?;
    Ok(())
}

/// Encodes an RGB buffer as PNG, compressed as well as the encoder can.
fn write_png(path: &Path, (w, h): (u32, u32), rgb: &[u8]) -> Result<(), String> {
    let file = std::fs::File::create(path).map_err(s)?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Best);
    enc.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
    let mut writer = enc.write_header().map_err(s)?;
    writer.write_image_data(rgb).map_err(s)?;
    writer.finish().map_err(s)
}

/// Writes `fig` as DIR/<file>.png and DIR/<file>.svg; returns both paths.
pub fn render(fig: &Figure, dir: &Path, size: (u32, u32)) -> Result<[PathBuf; 2], PlotError> {
    register_fonts();
    std::fs::create_dir_all(dir)
        .map_err(|e| PlotError::Output(format!("cannot create {}: {e}", dir.display())))?;
    let png = dir.join(format!("{}.png", fig.file));
    let svg = dir.join(format!("{}.svg", fig.file));
    {
        let mut buf = vec![255u8; size.0 as usize * size.1 as usize * 3];
        {
            let root = GlyphText {
                inner: BitMapBackend::with_buffer(&mut buf, size),
            }
            .into_drawing_area();
            draw_figure(&root, fig)
                .map_err(|e| PlotError::Output(format!("cannot draw {}: {e}", png.display())))?;
        }
        write_png(&png, size, &buf)
            .map_err(|e| PlotError::Output(format!("cannot write {}: {e}", png.display())))?;
    }
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        draw_figure(&root, fig)
            .map_err(|e| PlotError::Output(format!("cannot draw {}: {e}", svg.display())))?;
    }
    Ok([png, svg])
}
