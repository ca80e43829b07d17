//! `ftc report`: runs a scenario and the ablations the paper's comparison
//! figures need (in-process, the reference simulation), writes each run in
//! DIR/runs/<name>/, draws Figures 3-12 into DIR/figures/ and writes
//! DIR/report.md (a summary table and every figure with a caption).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Args;

use crate::plot::{self, Figure, PlotError, RunData};
use crate::ScenarioArgs;

#[derive(Args)]
pub struct ReportArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Output directory (runs/, figures/, report.md).
    #[arg(long)]
    pub out: PathBuf,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub quiet: bool,
}

/// One run of the report: its directory name, the flags it adds to the
/// scenario's, and how.
struct RunSpec {
    name: &'static str,
    flags: &'static str,
    apply: fn(&mut ScenarioArgs),
}

const RUNS: [RunSpec; 6] = [
    RunSpec {
        name: "main",
        flags: "",
        apply: |_| {},
    },
    RunSpec {
        name: "no_prediction",
        flags: "--no-prediction",
        apply: |a| a.no_prediction = true,
    },
    RunSpec {
        name: "no_prediction_no_ftc",
        flags: "--no-prediction --no-ftc",
        apply: |a| {
            a.no_prediction = true;
            a.no_ftc = true;
        },
    },
    RunSpec {
        name: "no_delay_comp",
        flags: "--no-delay-comp",
        apply: |a| a.no_delay_comp = true,
    },
    RunSpec {
        name: "no_ftc",
        flags: "--no-ftc",
        apply: |a| a.no_ftc = true,
    },
    RunSpec {
        name: "periodic",
        flags: "--trigger periodic",
        apply: |a| a.trigger = Some("periodic".into()),
    },
];

/// Runs one scenario variant and writes it to `dir`.
fn run_one(args: &ScenarioArgs, dir: &Path) -> Result<usize, PlotError> {
    let sc = args.load().map_err(|e| PlotError::Input(e.to_string()))?;
    let mut rec = ftc_sim::output::CsvRecorder::new(&sc.dims);
    let summary = ftc_sim::run(&sc, &mut rec);
    rec.write(dir, &summary)
        .map_err(|e| PlotError::Output(format!("cannot write {}: {e}", dir.display())))?;
    Ok(rec.stalls.len())
}

fn fmt_opt(x: Option<f64>) -> String {
    match x {
        Some(v) if v.is_finite() && v != 0.0 && v.abs() < 1e-3 => format!("{v:.1e}"),
        Some(v) => format!("{v:.4}"),
        None => "-".into(),
    }
}

/// The largest settled fault-estimate error of a run (over its faults).
fn max_fault_error(run: &RunData) -> Option<f64> {
    run.summary
        .faults
        .iter()
        .filter_map(|f| f.max_error_settled)
        .fold(None, |m: Option<f64>, v| {
            Some(match m {
                Some(m) if m >= v || m.is_nan() => m,
                _ => v,
            })
        })
}

fn table(runs: &[(&RunSpec, RunData)], base_flags: &str) -> String {
    let settle = runs[0].1.summary.settle_step;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "| run | options | follower transmissions | rms tracking error | max tracking error | max tracking error, k >= {settle} | trigger stalls | max fault-estimate error (settled) |"
    );
    t += "|---|---|---|---|---|---|---|---|\n";
    for (spec, run) in runs {
        let o = &run.summary.overall;
        let flags = [base_flags, spec.flags]
            .iter()
            .filter(|f| !f.is_empty())
            .copied()
            .collect::<Vec<_>>()
            .join(" ");
        let flags = if flags.is_empty() {
            "-".to_string()
        } else {
            flags
        };
        let _ = writeln!(
            t,
            "| {} | `{flags}` | {} / {} ({:.1}%) | {} | {} | {} | {} | {} |",
            spec.name,
            o.follower_transmissions,
            o.follower_steps,
            100.0 * o.transmission_rate,
            fmt_opt(o.rms_tracking_error),
            fmt_opt(o.max_tracking_error),
            fmt_opt(o.max_tracking_error_settled),
            o.stalls,
            fmt_opt(max_fault_error(run)),
        );
    }
    t
}

/// The flags the user gave on top of the scenario (for the table).
fn base_flags(a: &ScenarioArgs) -> String {
    let mut f = Vec::new();
    if let Some(s) = a.steps {
        f.push(format!("--steps {s}"));
    }
    if a.no_ftc {
        f.push("--no-ftc".into());
    }
    if a.no_delay_comp {
        f.push("--no-delay-comp".into());
    }
    if a.no_prediction {
        f.push("--no-prediction".into());
    }
    if let Some(t) = &a.trigger {
        f.push(format!("--trigger {t}"));
    }
    for p in &a.params {
        f.push(format!("-p {p}"));
    }
    f.join(" ")
}

/// The figures of the report, from the loaded runs (in RUNS order).
fn figures(runs: &[(&RunSpec, RunData)]) -> Vec<Figure> {
    let get = |name: &str| &runs.iter().find(|(s, _)| s.name == name).expect("run").1;
    let main = get("main");
    let periodic = get("periodic");
    let mut f12 = plot::fig12_triggers(main);
    f12.subtitle = format!(
        "{}; the periodic baseline (runs/periodic) transmits on {:.1}%",
        f12.subtitle,
        100.0 * periodic.summary.overall.transmission_rate
    );
    vec![
        plot::fig03_delays(main),
        plot::fig04_faults(main),
        plot::states_figure_named(
            get("no_prediction"),
            "fig05_states_no_prediction",
            "states without prediction",
        ),
        plot::states_figure_named(main, "fig06_states_prediction", "states with prediction"),
        plot::outputs_comparison(
            get("no_prediction_no_ftc"),
            main,
            "fig07_outputs_no_prediction_no_ftc",
            "outputs without prediction and without FTC",
            "no prediction, no FTC",
        ),
        plot::outputs_comparison(
            get("no_delay_comp"),
            main,
            "fig08_outputs_no_delay_comp",
            "outputs without delay compensation",
            "no delay compensation",
        ),
        plot::outputs_comparison(
            get("no_ftc"),
            main,
            "fig09_outputs_no_ftc",
            "outputs without fault tolerance",
            "no FTC",
        ),
        plot::outputs_figure_named(
            main,
            "fig10_outputs_compensated",
            "compensated outputs (the full scheme)",
        ),
        plot::fig11_tracking(main),
        f12,
    ]
}

/// Escapes the characters of plain text that Markdown would take as markup.
fn md_escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        if matches!(c, '_' | '|' | '*' | '[' | ']' | '<' | '>' | '`') {
            out.push('\\');
        }
        out.push(c);
    }
    out
}

fn markdown(runs: &[(&RunSpec, RunData)], figs: &[Figure], args: &ScenarioArgs) -> String {
    let main = &runs[0].1;
    let s = &main.summary;
    let mut md = String::new();
    let _ = writeln!(md, "# Report: scenario `{}`\n", s.scenario);
    let cmd: Vec<String> = std::iter::once("ftc".to_string())
        .chain(std::env::args().skip(1))
        .collect();
    let _ = writeln!(
        md,
        "Made by `{}` from `{}`: {} steps, {} followers, seed {}, coupling c = {}, tau_bar = {}. \
         Main run: {}.\n",
        cmd.join(" "),
        args.scenario.display(),
        s.steps,
        s.followers,
        s.seed,
        s.coupling,
        s.tau_bar,
        main.options_text()
    );
    md += "## Runs\n\n";
    md += "Each run is in `runs/<run>/` (trajectory.csv, packets.csv, summary.json). \
           Follower transmissions: firings of the followers' triggers over follower-steps. \
           Tracking error: `||x_i - x_0||` over followers and steps. \
           Fault-estimate error: max `|f_hat - f|` from ";
    let _ = writeln!(
        md,
        "{} steps after each fault's onset.\n",
        s.fault_settle_steps
    );
    md += &table(runs, &base_flags(args));
    if !s.faults.is_empty() {
        md += "\nFaults of the main run:\n\n| fault | agent | kind, component | shape | onset | max estimate error (settled) |\n|---|---|---|---|---|---|\n";
        for f in &s.faults {
            let _ = writeln!(
                md,
                "| {} | {} | {} {} | {} | {} | {} |",
                md_escape(&f.name),
                md_escape(&ftc_params::agent_name(f.agent)),
                f.kind,
                f.component,
                f.shape,
                f.onset,
                fmt_opt(f.max_error_settled)
            );
        }
    }
    md += "\n## Figures\n\n";
    for f in figs {
        let (t, c) = (md_escape(&f.title), md_escape(&f.caption));
        let _ = writeln!(
            md,
            "### {t}\n\n![{t}](figures/{}.png)\n\n{c} ([SVG](figures/{}.svg))\n",
            f.file, f.file
        );
    }
    md
}

fn report(a: &ReportArgs) -> Result<Vec<Figure>, PlotError> {
    // Check the scenario before running anything.
    a.scenario
        .load()
        .map_err(|e| PlotError::Input(e.to_string()))?;
    let mut runs = Vec::new();
    for spec in &RUNS {
        let mut args = a.scenario.clone();
        (spec.apply)(&mut args);
        let dir = a.out.join("runs").join(spec.name);
        let stalls = run_one(&args, &dir)?;
        let run = RunData::load(&dir)?;
        if !a.quiet {
            let o = &run.summary.overall;
            println!(
                "run {:<22} follower transmissions {:>5.1}%, rms tracking error {}, stalls {stalls}",
                spec.name,
                100.0 * o.transmission_rate,
                fmt_opt(o.rms_tracking_error)
            );
        }
        runs.push((spec, run));
    }
    let figs = figures(&runs);
    let fig_dir = a.out.join("figures");
    for f in &figs {
        plot::render(f, &fig_dir, plot::DEFAULT_SIZE)?;
    }
    let md = markdown(&runs, &figs, &a.scenario);
    let path = a.out.join("report.md");
    std::fs::write(&path, md)
        .map_err(|e| PlotError::Output(format!("cannot write {}: {e}", path.display())))?;
    Ok(figs)
}

pub fn run(a: ReportArgs) -> ExitCode {
    match report(&a) {
        Ok(figs) => {
            if !a.quiet {
                println!(
                    "wrote {}/report.md, {} figures in {}/figures (PNG and SVG)",
                    a.out.display(),
                    figs.len(),
                    a.out.display()
                );
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            e.exit_code()
        }
    }
}
