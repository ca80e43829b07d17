//! `ftc plot`: the paper's Figures 3-12 (as PNG and SVG) from one run
//! directory written by `ftc sim` or `ftc launch` (`trajectory.csv`,
//! `summary.json`, and `packets.csv` when there is one), whatever the
//! dimensions and the number of followers.
//!
//! A figure is first described as data ([`Figure`]: panels of series), then
//! rendered by one generic renderer to both backends, so the PNG and the SVG
//! show the same thing. Text uses DejaVu Sans embedded in the binary (the
//! `dejavu` crate), so no system font is needed.

mod data;
mod faults;
mod figure;
mod glyph;
mod layout;
mod network;
mod render;
mod tracking;
mod trajectories;
mod triggers;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Args;

pub use data::RunData;
pub use faults::fig04_faults;
pub use figure::{Figure, Panel, Series, Style};
pub use network::fig03_delays;
pub use render::render;
pub use tracking::fig11_tracking;
pub use trajectories::{
    outputs_comparison, outputs_figure, outputs_figure_named, states_figure, states_figure_named,
};
pub use triggers::fig12_triggers;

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
