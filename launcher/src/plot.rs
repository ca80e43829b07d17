//! `ftc plot`: the paper's Figures 3-12 (as PNG and SVG) from one run
//! directory written by `ftc sim` or `ftc launch` (`trajectory.csv`,
//! `summary.json`, and `packets.csv` when there is one), whatever the
//! dimensions and the number of followers.
//!
//! A figure is first described as data ([`Figure`]: panels of series), then
//! rendered by one generic renderer to both backends, so the PNG and the SVG
//! show the same thing. Text uses DejaVu Sans embedded in the binary (the
//! `dejavu` crate), so no system font is needed.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Once;

use clap::Args;
use plotters::chart::SeriesAnno;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters_backend::DrawingErrorKind;
use serde::Deserialize;

/// Figure size in pixels (PNG) and user units (SVG).
pub const DEFAULT_SIZE: (u32, u32) = (1200, 700);

// ---------------------------------------------------------------------------
// Errors

/// Why plotting failed: bad input (exit code 2) or cannot write (exit code 1).
#[derive(Debug)]
pub enum PlotError {
    Input(String),
    Output(String),
}

impl std::fmt::Display for PlotError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PlotError::Input(s) | PlotError::Output(s) => f.write_str(s),
        }
    }
}

impl PlotError {
    pub fn exit_code(&self) -> ExitCode {
        match self {
            PlotError::Input(_) => ExitCode::from(2),
            PlotError::Output(_) => ExitCode::from(1),
        }
    }
}

fn input_err(path: &Path, what: impl std::fmt::Display) -> PlotError {
    PlotError::Input(format!("{}: {what}", path.display()))
}

// ---------------------------------------------------------------------------
// The run directory

/// What the figures need from `summary.json` (other fields are ignored).
#[derive(Debug, Clone, Deserialize)]
pub struct RunSummary {
    pub scenario: String,
    pub steps: u64,
    pub followers: usize,
    pub settle_step: u64,
    #[serde(default)]
    pub fault_settle_steps: u64,
    pub tau_bar: u32,
    pub seed: u64,
    pub options: RunOptions,
    pub coupling: f64,
    pub overall: Overall,
    pub per_agent: Vec<AgentInfo>,
    #[serde(default)]
    pub faults: Vec<FaultInfo>,
    #[serde(default)]
    pub links: Vec<LinkInfo>,
}

#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
pub struct RunOptions {
    pub feedforward: bool,
    pub prediction: bool,
    pub delay_compensation: bool,
    pub ftc: bool,
}

#[derive(Debug, Clone, Deserialize)]
pub struct Overall {
    pub follower_transmissions: u64,
    pub follower_steps: u64,
    pub transmission_rate: f64,
    pub rms_tracking_error: Option<f64>,
    pub max_tracking_error: Option<f64>,
    pub max_tracking_error_settled: Option<f64>,
    pub stalls: u64,
}

#[derive(Debug, Clone, Deserialize)]
pub struct AgentInfo {
    pub trigger_law: String,
    pub transmissions: u64,
    pub transmission_rate: f64,
    pub stalls: u64,
}

#[derive(Debug, Clone, Deserialize)]
pub struct FaultInfo {
    pub name: String,
    pub agent: usize,
    pub kind: String,
    pub component: usize,
    pub shape: String,
    pub onset: u64,
    pub end: Option<u64>,
    pub max_error_settled: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct LinkInfo {
    pub channel: String,
    pub from: usize,
    pub to: usize,
    #[serde(default)]
    pub dropped: u64,
    pub delay_histogram: Vec<u64>,
}

/// One row of `packets.csv`.
#[derive(Debug, Clone, Copy)]
pub struct Packet {
    pub step: u64,
    pub sensor: bool,
    pub from: usize,
    pub to: usize,
    /// None: lost.
    pub delay: Option<u32>,
}

/// The dimensions read off the trajectory header.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Dims {
    pub n: usize,
    pub p: usize,
    pub m: usize,
    pub qa: usize,
    pub qs: usize,
}

/// A run directory, loaded.
pub struct RunData {
    pub dir: PathBuf,
    pub summary: RunSummary,
    pub dims: Dims,
    pub agents: usize,
    /// The steps k, ascending.
    pub steps: Vec<f64>,
    /// Column name (e.g. "x_hat_1") -> index into `values[agent]`.
    columns: HashMap<String, usize>,
    /// values[agent][column][step index]; NaN where a row is missing.
    values: Vec<Vec<Vec<f64>>>,
    pub packets: Option<Vec<Packet>>,
}

/// The column groups of trajectory.csv, in order.
const GROUPS: [&str; 8] = ["x", "y", "u", "x_hat", "f_a", "f_a_hat", "f_s", "f_s_hat"];
const SCALARS: [&str; 3] = ["triggered", "sigma", "err_norm"];

impl RunData {
    /// Loads `dir`: trajectory.csv and summary.json are required,
    /// packets.csv is optional.
    pub fn load(dir: &Path) -> Result<RunData, PlotError> {
        if !dir.is_dir() {
            return Err(input_err(dir, "not a run directory (does not exist)"));
        }
        let sp = dir.join("summary.json");
        let text = std::fs::read_to_string(&sp).map_err(|e| input_err(&sp, e))?;
        let summary: RunSummary = serde_json::from_str(&text)
            .map_err(|e| input_err(&sp, format!("malformed summary: {e}")))?;
        let tp = dir.join("trajectory.csv");
        let text = std::fs::read_to_string(&tp).map_err(|e| input_err(&tp, e))?;
        let mut run = parse_trajectory(&tp, &text, summary)?;
        run.dir = dir.to_path_buf();
        let pp = dir.join("packets.csv");
        if pp.is_file() {
            let text = std::fs::read_to_string(&pp).map_err(|e| input_err(&pp, e))?;
            run.packets = Some(parse_packets(&pp, &text, run.agents)?);
        }
        Ok(run)
    }

    /// Column `group_j` of `agent` over all steps (NaN if absent).
    pub fn series(&self, agent: usize, group: &str, j: usize) -> &[f64] {
        self.scalar(agent, &format!("{group}_{j}"))
    }

    /// A column by its full name.
    pub fn scalar(&self, agent: usize, name: &str) -> &[f64] {
        match self.columns.get(name) {
            Some(&c) => &self.values[agent][c],
            None => &[],
        }
    }

    pub fn name(&self, agent: usize) -> String {
        ftc_params::agent_name(agent)
    }

    /// The steps at which `agent`'s trigger fired.
    pub fn firings(&self, agent: usize) -> Vec<f64> {
        self.scalar(agent, "triggered")
            .iter()
            .zip(&self.steps)
            .filter(|(t, _)| **t >= 0.5)
            .map(|(_, k)| *k)
            .collect()
    }

    /// ||x_i(k) - x_0(k)|| over all steps.
    pub fn tracking_error(&self, agent: usize) -> Vec<f64> {
        (0..self.steps.len())
            .map(|s| {
                (0..self.dims.n)
                    .map(|j| {
                        let d = self.series(agent, "x", j)[s] - self.series(0, "x", j)[s];
                        d * d
                    })
                    .sum::<f64>()
                    .sqrt()
            })
            .collect()
    }

    /// "run paper (out/paper)".
    pub fn label(&self) -> String {
        format!("run {} ({})", self.summary.scenario, self.dir.display())
    }

    /// The trigger laws of the run, e.g. "paper" or "periodic".
    pub fn trigger_laws(&self) -> String {
        let laws: BTreeSet<&str> = self
            .summary
            .per_agent
            .iter()
            .map(|a| a.trigger_law.as_str())
            .collect();
        laws.into_iter().collect::<Vec<_>>().join("/")
    }

    /// The options of the run in words.
    pub fn options_text(&self) -> String {
        let o = &self.summary.options;
        let on = |b: bool| if b { "on" } else { "off" };
        format!(
            "prediction {}, delay compensation {}, FTC {}, feed-forward {}, trigger {}",
            on(o.prediction),
            on(o.delay_compensation),
            on(o.ftc),
            on(o.feedforward),
            self.trigger_laws()
        )
    }

    /// The subtitle every figure of this run carries.
    pub fn subtitle(&self) -> String {
        format!(
            "{}: {}; seed {}, c = {}",
            self.label(),
            self.options_text(),
            self.summary.seed,
            self.summary.coupling
        )
    }

    /// Distinct fault onsets, ascending.
    pub fn onsets(&self) -> Vec<u64> {
        let s: BTreeSet<u64> = self.summary.faults.iter().map(|f| f.onset).collect();
        s.into_iter().collect()
    }
}

fn parse_trajectory(path: &Path, text: &str, summary: RunSummary) -> Result<RunData, PlotError> {
    let mut lines = text.lines().enumerate();
    let header = match lines.next() {
        Some((_, h)) => h,
        None => return Err(input_err(path, "empty file (no header)")),
    };
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    if names.len() < 2 || names[0] != "step" || names[1] != "agent" {
        return Err(input_err(
            path,
            "line 1: not a trajectory header (expected `step,agent,x_0,...`)",
        ));
    }
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    let mut columns = HashMap::new();
    for (c, name) in names[2..].iter().enumerate() {
        let group_ok = name
            .rsplit_once('_')
            .filter(|(g, j)| GROUPS.contains(g) && j.parse::<usize>().is_ok());
        if let Some((g, j)) = group_ok {
            let j: usize = j.parse().unwrap_or(usize::MAX);
            let cnt = counts.entry(g).or_insert(0);
            if j != *cnt {
                return Err(input_err(
                    path,
                    format!("line 1: column {name} out of order (expected {g}_{cnt})"),
                ));
            }
            *cnt += 1;
        } else if !SCALARS.contains(name) {
            return Err(input_err(path, format!("line 1: unknown column `{name}`")));
        }
        if columns.insert(name.to_string(), c).is_some() {
            return Err(input_err(
                path,
                format!("line 1: duplicate column `{name}`"),
            ));
        }
    }
    for required in ["x_0", "y_0", "triggered"] {
        if !columns.contains_key(required) {
            return Err(input_err(
                path,
                format!("line 1: missing column `{required}`"),
            ));
        }
    }
    let dim = |g: &str| counts.get(g).copied().unwrap_or(0);
    let dims = Dims {
        n: dim("x"),
        p: dim("y"),
        m: dim("u"),
        qa: dim("f_a"),
        qs: dim("f_s"),
    };
    for (g, want) in [
        ("x_hat", dims.n),
        ("f_a_hat", dims.qa),
        ("f_s_hat", dims.qs),
    ] {
        if dim(g) != want {
            return Err(input_err(
                path,
                format!("line 1: {} columns {g}_*, expected {want}", dim(g)),
            ));
        }
    }
    let width = names.len();
    let mut rows: Vec<(u64, usize, Vec<f64>)> = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != width {
            return Err(input_err(
                path,
                format!("line {}: {} fields, expected {width}", i + 1, fields.len()),
            ));
        }
        let step: u64 = fields[0]
            .trim()
            .parse()
            .map_err(|_| input_err(path, format!("line {}: bad step `{}`", i + 1, fields[0])))?;
        let agent: usize = fields[1]
            .trim()
            .parse()
            .map_err(|_| input_err(path, format!("line {}: bad agent `{}`", i + 1, fields[1])))?;
        if agent > 100_000 {
            return Err(input_err(
                path,
                format!("line {}: agent {agent} out of range", i + 1),
            ));
        }
        let mut vals = Vec::with_capacity(width - 2);
        for (c, f) in fields[2..].iter().enumerate() {
            let v: f64 = f.trim().parse().map_err(|_| {
                input_err(
                    path,
                    format!("line {}: column {}: bad number `{f}`", i + 1, names[c + 2]),
                )
            })?;
            vals.push(v);
        }
        rows.push((step, agent, vals));
    }
    if rows.is_empty() {
        return Err(input_err(path, "no rows after the header"));
    }
    let agents = rows.iter().map(|r| r.1).max().unwrap_or(0) + 1;
    if agents < 2 {
        return Err(input_err(path, "no follower rows (agents 1..N)"));
    }
    if summary.per_agent.len() != agents {
        return Err(input_err(
            path,
            format!(
                "{agents} agents, but summary.json describes {}",
                summary.per_agent.len()
            ),
        ));
    }
    let step_set: BTreeSet<u64> = rows.iter().map(|r| r.0).collect();
    let index: HashMap<u64, usize> = step_set.iter().enumerate().map(|(i, &k)| (k, i)).collect();
    let ns = step_set.len();
    let mut values = vec![vec![vec![f64::NAN; ns]; width - 2]; agents];
    for (k, a, vals) in rows {
        let s = index[&k];
        for (c, v) in vals.into_iter().enumerate() {
            values[a][c][s] = v;
        }
    }
    Ok(RunData {
        dir: PathBuf::new(),
        summary,
        dims,
        agents,
        steps: step_set.into_iter().map(|k| k as f64).collect(),
        columns,
        values,
        packets: None,
    })
}

fn parse_packets(path: &Path, text: &str, agents: usize) -> Result<Vec<Packet>, PlotError> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim().starts_with("step,channel,from,to,delay") => {}
        _ => {
            return Err(input_err(
                path,
                "line 1: not a packets header (expected `step,channel,from,to,delay,copy_delay`)",
            ))
        }
    }
    let mut out = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let bad = |what: &str| input_err(path, format!("line {}: {what}", i + 1));
        if f.len() < 5 {
            return Err(bad(&format!("{} fields, expected 6", f.len())));
        }
        let step = f[0].parse().map_err(|_| bad("bad step"))?;
        let sensor = match f[1] {
            "sensor" => true,
            "actuator" => false,
            other => return Err(bad(&format!("unknown channel `{other}`"))),
        };
        let from: usize = f[2].parse().map_err(|_| bad("bad sender"))?;
        let to: usize = f[3].parse().map_err(|_| bad("bad receiver"))?;
        if from >= agents || to >= agents {
            return Err(bad("agent out of range"));
        }
        let delay = if f[4].is_empty() {
            None
        } else {
            Some(f[4].parse().map_err(|_| bad("bad delay"))?)
        };
        out.push(Packet {
            step,
            sensor,
            from,
            to,
            delay,
        });
    }
    Ok(out)
}

// ---------------------------------------------------------------------------
// Figures as data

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
const ONSET_GRAY: RGBColor = RGBColor(150, 150, 150);
const ESTIMATE_RED: RGBColor = RGBColor(214, 39, 40);

/// Black for the leader, the palette for followers.
pub fn agent_color(agent: usize) -> RGBColor {
    if agent == 0 {
        BLACK
    } else {
        PALETTE[(agent - 1) % PALETTE.len()]
    }
}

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

fn line(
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

fn xy(steps: &[f64], v: &[f64]) -> Vec<(f64, f64)> {
    steps.iter().copied().zip(v.iter().copied()).collect()
}

/// Dashed vertical lines at the fault onsets (one legend entry).
fn onset_series(run: &RunData) -> Option<Series> {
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

fn fig_no(file: &str) -> String {
    file.strip_prefix("fig")
        .and_then(|r| r.get(..2))
        .and_then(|d| d.parse::<u32>().ok())
        .map_or(String::new(), |d| format!("Fig. {d}: "))
}

/// Fig. 3: network delay of each sender's sensor packets over time.
pub fn fig03_delays(run: &RunData) -> Figure {
    let file = "fig03_delays".to_string();
    let mut panels = Vec::new();
    let tau = run.summary.tau_bar.max(1) as f64;
    let caption;
    if let Some(packets) = &run.packets {
        caption = "Delay of every sensor-channel packet over time, one panel per sending agent, one colour per receiver (crosses at 0: lost).".to_string();
        for s in 0..run.agents {
            let mine: Vec<&Packet> = packets.iter().filter(|p| p.sensor && p.from == s).collect();
            let receivers: BTreeSet<usize> = mine.iter().map(|p| p.to).collect();
            let nr = receivers.len();
            let mut series = Vec::new();
            let mut lost = Vec::new();
            let (mut sum, mut cnt) = (0.0, 0usize);
            for (ri, &r) in receivers.iter().enumerate() {
                let off = if nr > 1 {
                    (ri as f64 - (nr - 1) as f64 / 2.0) * (0.24 / (nr - 1) as f64)
                } else {
                    0.0
                };
                let mut pts = Vec::new();
                for p in mine.iter().filter(|p| p.to == r) {
                    match p.delay {
                        Some(d) => {
                            pts.push((p.step as f64, d as f64 + off));
                            sum += d as f64;
                            cnt += 1;
                        }
                        None => lost.push((p.step as f64, 0.0)),
                    }
                }
                series.push(Series {
                    label: Some(format!("to {}", run.name(r))),
                    color: agent_color(r),
                    style: Style::Points {
                        size: 2,
                        cross: false,
                    },
                    points: pts,
                });
            }
            let nlost = lost.len();
            if nlost > 0 {
                series.push(Series {
                    label: Some("lost (drawn at 0)".into()),
                    color: ESTIMATE_RED,
                    style: Style::Points {
                        size: 3,
                        cross: true,
                    },
                    points: lost,
                });
            }
            let mean = if cnt > 0 { sum / cnt as f64 } else { f64::NAN };
            let ymax = mine
                .iter()
                .filter_map(|p| p.delay)
                .max()
                .map_or(tau, |d| (d as f64).max(tau));
            panels.push(Panel {
                title: format!(
                    "packets sent by {}: {} packets, mean delay {mean:.2}, {nlost} lost",
                    run.name(s),
                    mine.len()
                ),
                x_label: "step k".into(),
                y_label: "delay (steps)".into(),
                series,
                x_range: Some(x_span(run)),
                y_range: Some((-0.4, ymax + 0.5)),
                integer_ticks: (false, true),
                y_names: Some(
                    std::iter::once("lost".to_string())
                        .chain((1..=ymax as u32).map(|d| d.to_string()))
                        .collect(),
                ),
            });
        }
    } else {
        caption = "Histogram of sensor-channel delays per link, one panel per sending agent (no packets.csv in this run).".to_string();
        for s in 0..run.agents {
            let links: Vec<&LinkInfo> = run
                .summary
                .links
                .iter()
                .filter(|l| l.channel == "sensor" && l.from == s)
                .collect();
            let nl = links.len().max(1);
            let w = 0.8 / nl as f64;
            let series = links
                .iter()
                .enumerate()
                .map(|(li, l)| Series {
                    label: Some(format!("to {}", run.name(l.to))),
                    color: agent_color(l.to),
                    style: Style::Bars { width: w },
                    points: l
                        .delay_histogram
                        .iter()
                        .enumerate()
                        .map(|(t, &c)| (t as f64 - 0.4 + w * (li as f64 + 0.5), c as f64))
                        .collect(),
                })
                .collect();
            let delivered: u64 = links.iter().flat_map(|l| &l.delay_histogram).sum();
            let lost: u64 = links.iter().map(|l| l.dropped).sum();
            panels.push(Panel {
                title: format!(
                    "packets sent by {}: {delivered} delivered, {lost} lost",
                    run.name(s)
                ),
                x_label: "delay (steps)".into(),
                y_label: "packets delivered".into(),
                series,
                x_range: Some((-0.6, tau + 0.6)),
                y_range: None,
                y_names: None,
                integer_ticks: (true, true),
            });
        }
    }
    let n = panels.len();
    let subtitle = if run.packets.is_some() {
        format!(
            "{}; colour = receiver (a follower's own controller included), offset by up to 0.12 step vertically",
            run.subtitle()
        )
    } else {
        format!("{}; from summary.json delay histograms", run.subtitle())
    };
    Figure {
        title: format!(
            "{}network delay per agent, {}",
            fig_no(&file),
            run.summary.scenario
        ),
        file,
        subtitle,
        caption,
        panels,
        grid: grid_for(n),
        shared_legend: true,
    }
}

fn x_span(run: &RunData) -> (f64, f64) {
    let a = run.steps.first().copied().unwrap_or(0.0);
    let b = run.steps.last().copied().unwrap_or(1.0);
    (a, if b > a { b } else { a + 1.0 })
}

/// Fig. 4: each injected fault component and its estimate.
pub fn fig04_faults(run: &RunData) -> Figure {
    let file = "fig04_faults".to_string();
    let mut panels = Vec::new();
    for a in 0..run.agents {
        for (kind, truth, est, q, sym) in [
            ("actuator", "f_a", "f_a_hat", run.dims.qa, "f_a"),
            ("sensor", "f_s", "f_s_hat", run.dims.qs, "f_s"),
        ] {
            for j in 0..q {
                let t = run.series(a, truth, j);
                if !t.iter().any(|v| *v != 0.0) {
                    continue;
                }
                let e = run.series(a, est, j);
                let faults: Vec<String> = run
                    .summary
                    .faults
                    .iter()
                    .filter(|f| f.agent == a && f.kind == kind && f.component == j)
                    .map(|f| match f.end {
                        Some(end) => format!("{} from k = {} to {end}", f.shape, f.onset),
                        None => format!("{} from k = {}", f.shape, f.onset),
                    })
                    .collect();
                let what = if faults.is_empty() {
                    String::new()
                } else {
                    format!(": {}", faults.join(", "))
                };
                panels.push(Panel {
                    title: format!("{}, {kind} fault {sym},{j}{what}", run.name(a)),
                    x_label: "step k".into(),
                    y_label: format!("{sym},{j}"),
                    series: vec![
                        line(
                            Some(format!("true {sym},{j}")),
                            BLACK,
                            2,
                            false,
                            xy(&run.steps, t),
                        ),
                        line(
                            Some(format!("estimate of {sym},{j}")),
                            ESTIMATE_RED,
                            2,
                            true,
                            xy(&run.steps, e),
                        ),
                    ],
                    x_range: Some(x_span(run)),
                    ..Panel::default()
                });
            }
        }
    }
    if panels.is_empty() {
        let mut series = Vec::new();
        for a in 0..run.agents {
            for j in 0..run.dims.qa {
                series.push(line(
                    Some(format!("{} f_a,{j} hat", run.name(a))),
                    agent_color(a),
                    1,
                    true,
                    xy(&run.steps, run.series(a, "f_a_hat", j)),
                ));
            }
        }
        panels.push(Panel {
            title: "no fault injected in this run: the actuator-fault estimates".into(),
            x_label: "step k".into(),
            y_label: "f_a hat".into(),
            series,
            x_range: Some(x_span(run)),
            ..Panel::default()
        });
    }
    let n = panels.len();
    Figure {
        title: format!("{}injected faults (solid) and their estimates (dashed), {}", fig_no(&file), run.summary.scenario),
        file,
        subtitle: run.subtitle(),
        caption: "Every injected fault component (solid) and the observer's estimate of it (dashed), per agent.".into(),
        panels,
        grid: grid_for(n),
        shared_legend: false,
    }
}

/// One panel per component of `group` ("x" or "y"), every agent a line.
fn agent_panels(run: &RunData, group: &str, count: usize, what: &str, suffix: &str) -> Vec<Panel> {
    (0..count)
        .map(|j| {
            let mut series: Vec<Series> = (0..run.agents)
                .map(|a| {
                    line(
                        Some(run.name(a)),
                        agent_color(a),
                        if a == 0 { 3 } else { 2 },
                        false,
                        xy(&run.steps, run.series(a, group, j)),
                    )
                })
                .collect();
            // The leader on top.
            series.rotate_left(1);
            series.extend(onset_series(run));
            Panel {
                title: format!("{what} {group}_{j} of every agent{suffix}"),
                x_label: "step k".into(),
                y_label: format!("{group}_{j}"),
                series,
                x_range: Some(x_span(run)),
                ..Panel::default()
            }
        })
        .collect()
}

/// The states figure of one run: fig05 without prediction, fig06 with.
pub fn states_figure(run: &RunData) -> Figure {
    if run.summary.options.prediction {
        states_figure_named(run, "fig06_states_prediction", "states with prediction")
    } else {
        states_figure_named(
            run,
            "fig05_states_no_prediction",
            "states without prediction",
        )
    }
}

/// The states of every agent, one panel per state component.
pub fn states_figure_named(run: &RunData, file: &str, what: &str) -> Figure {
    let panels = agent_panels(run, "x", run.dims.n, "state", "");
    Figure {
        title: format!("{}{what}, {}", fig_no(file), run.summary.scenario),
        file: file.into(),
        subtitle: run.subtitle(),
        caption: format!(
            "States x of the leader (black) and every follower, {what}; {}.",
            run.options_text()
        ),
        grid: grid_for(panels.len()),
        panels,
        shared_legend: true,
    }
}

/// The file name and words of an outputs figure for a run's options.
pub fn outputs_name(o: &RunOptions) -> (String, String) {
    match (o.prediction, o.delay_compensation, o.ftc) {
        (true, true, true) => (
            "fig10_outputs_compensated".into(),
            "compensated outputs (the full scheme)".into(),
        ),
        (false, true, false) => (
            "fig07_outputs_no_prediction_no_ftc".into(),
            "outputs without prediction and without FTC".into(),
        ),
        (true, false, true) => (
            "fig08_outputs_no_delay_comp".into(),
            "outputs without delay compensation".into(),
        ),
        (true, true, false) => (
            "fig09_outputs_no_ftc".into(),
            "outputs without fault tolerance".into(),
        ),
        _ => {
            let mut off = Vec::new();
            if !o.prediction {
                off.push("prediction");
            }
            if !o.delay_compensation {
                off.push("delay_comp");
            }
            if !o.ftc {
                off.push("ftc");
            }
            (
                format!("outputs_no_{}", off.join("_no_")),
                format!(
                    "outputs without {}",
                    off.join(", without ").replace('_', " ")
                ),
            )
        }
    }
}

/// The outputs figure of one run, named by its options (fig07..fig10).
pub fn outputs_figure(run: &RunData) -> Figure {
    let (file, what) = outputs_name(&run.summary.options);
    outputs_figure_named(run, &file, &what)
}

/// The outputs of every agent, one panel per output component.
pub fn outputs_figure_named(run: &RunData, file: &str, what: &str) -> Figure {
    let panels = agent_panels(run, "y", run.dims.p, "output", "");
    Figure {
        title: format!("{}{what}, {}", fig_no(file), run.summary.scenario),
        subtitle: run.subtitle(),
        caption: format!(
            "Outputs y = C x + F f_s of the leader (black) and every follower, {what}; {}.",
            run.options_text()
        ),
        file: file.into(),
        grid: grid_for(panels.len()),
        panels,
        shared_legend: true,
    }
}

/// An ablation's outputs (left) beside the full scheme's (right), one row
/// per output component (`ftc report`'s fig07..fig09). `tag` names the
/// ablation in the panel titles. A row shares its y scale unless one run's
/// range is more than 4 times the other's (a diverging ablation).
pub fn outputs_comparison(
    ablation: &RunData,
    full: &RunData,
    file: &str,
    what: &str,
    tag: &str,
) -> Figure {
    let left = agent_panels(ablation, "y", ablation.dims.p, "output", "");
    let right = agent_panels(full, "y", full.dims.p, "output", "");
    let mut panels = Vec::new();
    let mut shared_all = true;
    for (j, (mut l, mut r)) in left.into_iter().zip(right).enumerate() {
        l.title = format!("y_{j}, {tag}");
        r.title = format!("y_{j}, full scheme");
        let (_, a) = panel_ranges(&l);
        let (_, b) = panel_ranges(&r);
        let (sa, sb) = (a.1 - a.0, b.1 - b.0);
        if sa.max(sb) <= 4.0 * sa.min(sb) {
            let u = (a.0.min(b.0), a.1.max(b.1));
            l.y_range = Some(u);
            r.y_range = Some(u);
        } else {
            shared_all = false;
        }
        panels.push(l);
        panels.push(r);
    }
    let scales = if shared_all {
        "both columns on the same y scale"
    } else {
        "the columns differ too much for one y scale: each panel has its own"
    };
    let own = if shared_all {
        ""
    } else {
        "; each panel has its own y scale"
    };
    Figure {
        title: format!(
            "{}{what} (left) vs the full scheme (right), {}",
            fig_no(file),
            ablation.summary.scenario
        ),
        file: file.into(),
        subtitle: format!(
            "left: {}: {}; right: {}: {}{own}",
            ablation.label(),
            ablation.options_text(),
            full.label(),
            full.options_text()
        ),
        caption: format!(
            "Outputs y of every agent, {what} (left column) beside the full scheme (right column); {scales}."
        ),
        grid: (ablation.dims.p.min(full.dims.p).max(1), 2),
        panels,
        shared_legend: true,
    }
}

/// Fig. 11: ||x_i - x_0|| per follower, linear and log10.
pub fn fig11_tracking(run: &RunData) -> Figure {
    let file = "fig11_tracking_errors".to_string();
    let mut lin = Vec::new();
    let mut log = Vec::new();
    for a in 1..run.agents {
        let e = run.tracking_error(a);
        lin.push(line(
            Some(run.name(a)),
            agent_color(a),
            2,
            false,
            xy(&run.steps, &e),
        ));
        let l: Vec<f64> = e.iter().map(|v| v.max(1e-12).log10()).collect();
        log.push(line(
            Some(run.name(a)),
            agent_color(a),
            2,
            false,
            xy(&run.steps, &l),
        ));
    }
    let settle = Series {
        label: Some(format!("settled from k = {}", run.summary.settle_step)),
        color: RGBColor(60, 60, 200),
        style: Style::VLine,
        points: vec![(run.summary.settle_step as f64, 0.0)],
    };
    for s in [&mut lin, &mut log] {
        s.extend(onset_series(run));
        s.push(settle.clone());
    }
    let f = |x: Option<f64>| x.map_or("-".into(), |v| format!("{v:.4}"));
    let o = &run.summary.overall;
    Figure {
        title: format!(
            "{}tracking errors ||x_i - x_0|| per follower, {}",
            fig_no(&file),
            run.summary.scenario
        ),
        subtitle: format!(
            "{}; rms {}, max {}, max after settling {}",
            run.subtitle(),
            f(o.rms_tracking_error),
            f(o.max_tracking_error),
            f(o.max_tracking_error_settled)
        ),
        caption: "Tracking error ||x_i - x_0|| of every follower, linear (top) and log10 (bottom)."
            .into(),
        file,
        panels: vec![
            Panel {
                title: "||x_i(k) - x_0(k)||".into(),
                x_label: "step k".into(),
                y_label: "||x_i - x_0||".into(),
                series: lin,
                x_range: Some(x_span(run)),
                ..Panel::default()
            },
            Panel {
                title: "log10 ||x_i(k) - x_0(k)||".into(),
                x_label: "step k".into(),
                y_label: "log10 ||x_i - x_0||".into(),
                series: log,
                x_range: Some(x_span(run)),
                ..Panel::default()
            },
        ],
        grid: (2, 1),
        shared_legend: true,
    }
}

/// Fig. 12: the event-trigger firing instants, one raster row per agent.
pub fn fig12_triggers(run: &RunData) -> Figure {
    let file = "fig12_trigger_instants".to_string();
    let mut series = Vec::new();
    let mut names = Vec::new();
    for a in 0..run.agents {
        let fired = run.firings(a);
        let (tx, rate, stalls) = run
            .summary
            .per_agent
            .get(a)
            .map_or((fired.len() as u64, f64::NAN, 0), |p| {
                (p.transmissions, p.transmission_rate, p.stalls)
            });
        let stall = if stalls > 0 {
            format!(", {stalls} stall(s)")
        } else {
            String::new()
        };
        series.push(Series {
            label: Some(format!(
                "{}: {tx} firings, {:.1}% of steps{stall}",
                run.name(a),
                100.0 * rate
            )),
            color: agent_color(a),
            style: Style::Ticks { half: 0.38 },
            // The leader on the top row.
            points: fired
                .into_iter()
                .map(|k| (k, (run.agents - 1 - a) as f64))
                .collect(),
        });
        names.push(run.name(a));
    }
    names.reverse();
    series.extend(onset_series(run));
    let o = &run.summary.overall;
    Figure {
        title: format!("{}event-trigger firing instants per agent, {}", fig_no(&file), run.summary.scenario),
        subtitle: format!(
            "{}; followers transmit on {:.1}% of follower-steps ({} of {})",
            run.subtitle(),
            100.0 * o.transmission_rate,
            o.follower_transmissions,
            o.follower_steps
        ),
        caption: "Steps at which each agent's event trigger fired (one row per agent), with each agent's transmission rate.".into(),
        file,
        panels: vec![Panel {
            title: "a tick marks a step on which the agent transmitted".into(),
            x_label: "step k".into(),
            y_label: "agent".into(),
            series,
            x_range: Some(x_span(run)),
            y_range: Some((-0.6, run.agents as f64 - 0.4)),
            y_names: Some(names),
            integer_ticks: (true, false),
        }],
        grid: (1, 1),
        shared_legend: true,
    }
}

/// Every figure of one run, as `ftc plot` draws them.
pub fn run_figures(run: &RunData) -> Vec<Figure> {
    vec![
        fig03_delays(run),
        fig04_faults(run),
        states_figure(run),
        outputs_figure(run),
        fig11_tracking(run),
        fig12_triggers(run),
    ]
}

// ---------------------------------------------------------------------------
// Rendering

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

fn finite_range(vals: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    // Beyond 1e150 a span would overflow: such values are off the chart.
    for v in vals.filter(|v| v.is_finite() && v.abs() <= 1e150) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    (lo <= hi).then_some((lo, hi))
}

fn padded(r: Option<(f64, f64)>, frac: f64) -> (f64, f64) {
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

fn panel_ranges(p: &Panel) -> ((f64, f64), (f64, f64)) {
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
fn best_corner(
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
fn fit_size(text: &str, width: f64, max: f64, min: f64, bold: bool) -> f64 {
    let mut size = max;
    while size > min && glyph::text_width(text, size, bold) > width {
        size -= 1.0;
    }
    size
}

/// Splits `text` at "; " into at most three lines that fit `width`, then
/// shrinks the font until every line fits.
fn wrap(text: &str, width: f64, max: f64, min: f64) -> (Vec<String>, f64) {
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
fn tick_formatter((lo, hi): (f64, f64), integer: bool) -> impl Fn(&f64) -> String {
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

fn split_finite(pts: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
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

fn s_<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    p: &Panel,
    legend: bool,
) -> Result<(), String> {
    let (xr, mut yr) = panel_ranges(p);
    let y_area = if p.y_names.is_some() { 100 } else { 72 };
    let (aw, ah) = area.dim_in_pixel();
    // Where the legend goes: a free corner, or headroom made above the data.
    let labels: Vec<&String> = p.series.iter().filter_map(|s| s.label.as_ref()).collect();
    let mut corner = SeriesLabelPosition::UpperRight;
    if legend && !labels.is_empty() {
        let plot_w = (aw as f64 - y_area as f64 - 22.0).max(50.0);
        let plot_h = (ah as f64 - 80.0).max(50.0);
        let text_w = labels
            .iter()
            .map(|l| glyph::text_width(l, 13.0, false))
            .fold(0.0, f64::max);
        let w = ((text_w + 60.0) / plot_w).min(1.0);
        let h = ((labels.len() as f64 * 19.0 + 22.0) / plot_h).min(0.8);
        let (pos, n) = best_corner(p, xr, yr, w, h);
        corner = pos;
        if n > 0 && p.y_range.is_none() {
            yr.1 = yr.0 + (yr.1 - yr.0) / (1.0 - h);
            corner = SeriesLabelPosition::UpperRight;
        }
    }
    let csize = fit_size(&p.title, aw as f64 - 12.0, 15.0, 10.0, false);
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, (FONT, csize))
        .margin(6)
        .margin_right(16)
        .x_label_area_size(42)
        .y_label_area_size(y_area)
        .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
        .map_err(s)?;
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
    {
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
        mesh.draw().map_err(s)?;
    }
    for ser in &p.series {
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
    }
    if legend && !labels.is_empty() {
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

mod glyph {
    //! PNG text rendering with the embedded font.
    use plotters::prelude::DrawingBackend;
    use plotters_backend::{
        BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingErrorKind,
    };

    /// A backend that draws text itself with ab_glyph (correct glyph bearings
    /// and kerning; plotters' own ab_glyph text drops the left side bearing),
    /// and delegates everything else. Used for the PNG; the SVG keeps `<text>`.
    pub(super) struct GlyphText<DB> {
        pub(super) inner: DB,
    }

    struct Fonts {
        regular: ab_glyph::FontRef<'static>,
        bold: ab_glyph::FontRef<'static>,
    }

    fn fonts() -> &'static Fonts {
        static F: std::sync::OnceLock<Fonts> = std::sync::OnceLock::new();
        F.get_or_init(|| Fonts {
            regular: ab_glyph::FontRef::try_from_slice(dejavu::sans::regular())
                .expect("embedded DejaVu Sans"),
            bold: ab_glyph::FontRef::try_from_slice(dejavu::sans::bold())
                .expect("embedded DejaVu Sans Bold"),
        })
    }

    /// Lays out `text` at pixel scale `size`: (width, height, ascent) and, if
    /// `draw` is given, calls it with every covered pixel of the unrotated
    /// box whose top-left corner is (0, 0).
    fn glyph_layout(
        text: &str,
        size: f64,
        bold: bool,
        mut draw: Option<&mut dyn FnMut(i32, i32, f32)>,
    ) -> (i32, i32) {
        use ab_glyph::{Font, ScaleFont};
        let f = fonts();
        let font = if bold { &f.bold } else { &f.regular };
        let sf = font.as_scaled(ab_glyph::PxScale::from(size as f32));
        let ascent = sf.ascent();
        let mut caret = 0f32;
        let mut prev: Option<ab_glyph::GlyphId> = None;
        for c in text.chars() {
            let id = sf.glyph_id(c);
            if let Some(p) = prev {
                caret += sf.kern(p, id);
            }
            if let Some(d) = draw.as_mut() {
                let g = id.with_scale_and_position(sf.scale(), ab_glyph::point(caret, ascent));
                if let Some(o) = font.outline_glyph(g) {
                    let b = o.px_bounds();
                    let (bx, by) = (b.min.x as i32, b.min.y as i32);
                    o.draw(|x, y, cov| d(bx + x as i32, by + y as i32, cov));
                }
            }
            caret += sf.h_advance(id);
            prev = Some(id);
        }
        (
            caret.ceil() as i32,
            (sf.ascent() - sf.descent()).ceil() as i32,
        )
    }

    /// The width in pixels of `text` at `size`.
    pub(super) fn text_width(text: &str, size: f64, bold: bool) -> f64 {
        glyph_layout(text, size, bold, None).0 as f64
    }

    impl<DB: DrawingBackend> DrawingBackend for GlyphText<DB> {
        type ErrorType = DB::ErrorType;
        fn get_size(&self) -> (u32, u32) {
            self.inner.get_size()
        }
        fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
            self.inner.ensure_prepared()
        }
        fn present(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
            self.inner.present()
        }
        fn draw_pixel(
            &mut self,
            point: BackendCoord,
            color: BackendColor,
        ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
            self.inner.draw_pixel(point, color)
        }
        fn draw_line<S: BackendStyle>(
            &mut self,
            from: BackendCoord,
            to: BackendCoord,
            style: &S,
        ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
            self.inner.draw_line(from, to, style)
        }
        fn draw_rect<S: BackendStyle>(
            &mut self,
            upper_left: BackendCoord,
            bottom_right: BackendCoord,
            style: &S,
            fill: bool,
        ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
            self.inner.draw_rect(upper_left, bottom_right, style, fill)
        }
        fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
            &mut self,
            path: I,
            style: &S,
        ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
            self.inner.draw_path(path, style)
        }
        fn draw_circle<S: BackendStyle>(
            &mut self,
            center: BackendCoord,
            radius: u32,
            style: &S,
            fill: bool,
        ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
            self.inner.draw_circle(center, radius, style, fill)
        }
        fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
            &mut self,
            vert: I,
            style: &S,
        ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
            self.inner.fill_polygon(vert, style)
        }
        fn blit_bitmap(
            &mut self,
            pos: BackendCoord,
            (iw, ih): (u32, u32),
            src: &[u8],
        ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
            self.inner.blit_bitmap(pos, (iw, ih), src)
        }
        fn estimate_text_size<TStyle: BackendTextStyle>(
            &self,
            text: &str,
            style: &TStyle,
        ) -> Result<(u32, u32), DrawingErrorKind<Self::ErrorType>> {
            let bold = matches!(style.style(), plotters_backend::FontStyle::Bold);
            let (w, h) = glyph_layout(text, style.size(), bold, None);
            Ok((w.max(0) as u32, h.max(0) as u32))
        }
        fn draw_text<TStyle: BackendTextStyle>(
            &mut self,
            text: &str,
            style: &TStyle,
            pos: BackendCoord,
        ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
            use plotters_backend::text_anchor::{HPos as H, VPos as V};
            let color = style.color();
            if color.alpha == 0.0 {
                return Ok(());
            }
            let bold = matches!(style.style(), plotters_backend::FontStyle::Bold);
            let (w, h) = glyph_layout(text, style.size(), bold, None);
            let anchor = style.anchor();
            let dx = match anchor.h_pos {
                H::Left => 0,
                H::Center => -w / 2,
                H::Right => -w,
            };
            let dy = match anchor.v_pos {
                V::Top => 0,
                V::Center => -h / 2,
                V::Bottom => -h,
            };
            let trans = style.transform();
            let (sw, sh) = self.inner.get_size();
            let mut pixels = Vec::new();
            glyph_layout(
                text,
                style.size(),
                bold,
                Some(&mut |x, y, cov| pixels.push((x, y, cov))),
            );
            for (x, y, cov) in pixels {
                if cov <= 0.0 {
                    continue;
                }
                let (x, y) = trans.transform(x + dx, y + dy);
                let (x, y) = (pos.0 + x, pos.1 + y);
                if x >= 0 && y >= 0 && (x as u32) < sw && (y as u32) < sh {
                    self.inner.draw_pixel(
                        (x, y),
                        BackendColor {
                            alpha: color.alpha * cov.min(1.0) as f64,
                            rgb: color.rgb,
                        },
                    )?;
                }
            }
            Ok(())
        }
    }
}
use glyph::GlyphText;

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

/// Loads RUN_DIR and draws its figures into `out`; returns the figures.
pub fn plot_run(run_dir: &Path, out: &Path, size: (u32, u32)) -> Result<Vec<Figure>, PlotError> {
    let run = RunData::load(run_dir)?;
    let figs = run_figures(&run);
    for f in &figs {
        render(f, out, size)?;
    }
    Ok(figs)
}

// ---------------------------------------------------------------------------
// The command

#[derive(Args)]
pub struct PlotArgs {
    /// A run directory (trajectory.csv, summary.json, optional packets.csv).
    pub run_dir: PathBuf,
    /// Where to write the figures (default RUN_DIR/figures).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Figure width in pixels.
    #[arg(long, default_value_t = DEFAULT_SIZE.0)]
    pub width: u32,
    /// Figure height in pixels.
    #[arg(long, default_value_t = DEFAULT_SIZE.1)]
    pub height: u32,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub quiet: bool,
}

pub fn run(a: PlotArgs) -> ExitCode {
    if a.width < 200 || a.height < 150 || a.width > 10_000 || a.height > 10_000 {
        eprintln!(
            "error: figure size {}x{} out of range (200x150 .. 10000x10000)",
            a.width, a.height
        );
        return ExitCode::from(2);
    }
    let out = a.out.clone().unwrap_or_else(|| a.run_dir.join("figures"));
    match plot_run(&a.run_dir, &out, (a.width, a.height)) {
        Ok(figs) => {
            if !a.quiet {
                for f in &figs {
                    println!("wrote {}/{}.png, .svg: {}", out.display(), f.file, f.title);
                }
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            e.exit_code()
        }
    }
}
