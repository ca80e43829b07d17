//! `ftc sweep`: the closed loop against packet loss. Runs a scenario (the
//! reference simulation) over a range of loss rates, with Bernoulli loss
//! and with Gilbert-Elliott bursts of the same mean rate, optionally with
//! reordering and duplication, over several seeds, and writes
//! `sweep.csv` (one row per run), `sweep.md` (a table of the medians) and
//! `sweep.png` / `sweep.svg` (tracking error and transmissions against loss).

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use ftc_params::ParamValue;

use crate::ScenarioArgs;

#[derive(Args)]
pub struct SweepArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Output directory (sweep.csv, sweep.md, sweep.png, sweep.svg).
    #[arg(long)]
    pub out: PathBuf,
    /// Loss rates to run (comma-separated).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0,0.05,0.1,0.2,0.3,0.4,0.5"
    )]
    pub loss: Vec<f64>,
    /// Seeds per point.
    #[arg(long, default_value_t = 5)]
    pub seeds: u64,
    /// Mean burst length (packets) of the Gilbert-Elliott runs.
    #[arg(long, default_value_t = 4.0)]
    pub burst_length: f64,
    /// Reordering probability of every run.
    #[arg(long, default_value_t = 0.0)]
    pub reorder: f64,
    /// Duplication probability of every run.
    #[arg(long, default_value_t = 0.0)]
    pub duplicate: f64,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub quiet: bool,
}

/// The loss of a sweep's runs: independent, or in bursts of the same
/// mean rate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LossModel {
    Bernoulli,
    /// Gilbert-Elliott: every packet lost in the bad state.
    Burst,
}

impl LossModel {
    pub const ALL: [LossModel; 2] = [LossModel::Bernoulli, LossModel::Burst];

    /// The name in sweep.csv and sweep.md.
    pub fn name(self) -> &'static str {
        match self {
            LossModel::Bernoulli => "bernoulli",
            LossModel::Burst => "burst",
        }
    }
}

/// One run of the sweep.
#[derive(Debug, Clone)]
pub struct Point {
    pub model: LossModel,
    pub loss: f64,
    pub seed: u64,
    pub dropped_rate: f64,
    pub transmission_rate: f64,
    pub rms_tracking_error: f64,
    pub max_tracking_error_settled: f64,
    pub stale_or_duplicate: u64,
}

fn overrides(
    base: &ScenarioArgs,
    model: LossModel,
    loss: f64,
    seed: u64,
    burst: f64,
    reorder: f64,
    duplicate: f64,
) -> ScenarioArgs {
    let mut a = base.clone();
    let mut p = |k: &str, v: ParamValue| {
        a.params.push(format!(
            "{k}:={}",
            match v {
                ParamValue::String(s) => s,
                other => other.to_string(),
            }
        ))
    };
    p("network.seed", ParamValue::Integer(seed as i64));
    p("network.reorder", ParamValue::Double(reorder));
    p("network.duplicate", ParamValue::Double(duplicate));
    if model == LossModel::Bernoulli {
        p("network.loss_model", ParamValue::String("bernoulli".into()));
        p("network.loss", ParamValue::Double(loss));
    } else {
        // Gilbert: lost in the bad state, mean burst length 1 / p_bad_good,
        // stationary loss p_gb / (p_gb + p_bg) = loss.
        let p_bg = (1.0 / burst).min(1.0);
        let p_gb = if loss >= 1.0 {
            1.0
        } else {
            (loss * p_bg / (1.0 - loss)).min(1.0)
        };
        p(
            "network.loss_model",
            ParamValue::String("gilbert_elliott".into()),
        );
        p("network.loss", ParamValue::Double(0.0));
        p("network.burst.p_good_bad", ParamValue::Double(p_gb));
        p("network.burst.p_bad_good", ParamValue::Double(p_bg));
        p("network.burst.loss_good", ParamValue::Double(0.0));
        p("network.burst.loss_bad", ParamValue::Double(1.0));
    }
    a
}

/// Runs the sweep (in-process, deterministic).
pub fn sweep(a: &SweepArgs) -> Result<Vec<Point>, String> {
    let mut out = Vec::new();
    for model in LossModel::ALL {
        for &loss in &a.loss {
            if !(0.0..=1.0).contains(&loss) {
                return Err(format!("--loss {loss} is not a probability"));
            }
            for seed in 1..=a.seeds.max(1) {
                let args = overrides(
                    &a.scenario,
                    model,
                    loss,
                    seed,
                    a.burst_length,
                    a.reorder,
                    a.duplicate,
                );
                let sc = args.load().map_err(|e| e.to_string())?;
                let s = ftc_sim::run(&sc, &mut ftc_sim::NoRecorder);
                let sent: u64 = s.links.iter().map(|l| l.sent).sum();
                let o = &s.overall;
                out.push(Point {
                    model,
                    loss,
                    seed,
                    dropped_rate: if sent == 0 {
                        0.0
                    } else {
                        o.dropped_packets as f64 / sent as f64
                    },
                    transmission_rate: o.transmission_rate,
                    rms_tracking_error: o.rms_tracking_error.unwrap_or(f64::NAN),
                    max_tracking_error_settled: o.max_tracking_error_settled.unwrap_or(f64::NAN),
                    stale_or_duplicate: o.actuator_arrivals.stale + o.actuator_arrivals.duplicate,
                });
            }
        }
    }
    Ok(out)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

/// The medians per (model, loss), as a Markdown table.
pub fn table(points: &[Point]) -> String {
    let mut s = String::from("| loss model | loss | packets dropped | follower transmissions | rms tracking error | max tracking error, settled |\n|---|---|---|---|---|---|\n");
    let mut keys: Vec<(LossModel, f64)> = Vec::new();
    for p in points {
        if !keys.iter().any(|(m, l)| *m == p.model && *l == p.loss) {
            keys.push((p.model, p.loss));
        }
    }
    for (m, l) in keys {
        let sel: Vec<&Point> = points
            .iter()
            .filter(|p| p.model == m && p.loss == l)
            .collect();
        let med = |f: fn(&Point) -> f64| median(sel.iter().map(|p| f(p)).collect());
        let _ = writeln!(
            s,
            "| {} | {:.0}% | {:.1}% | {:.1}% | {:.4} | {:.4} |",
            m.name(),
            100.0 * l,
            100.0 * med(|p| p.dropped_rate),
            100.0 * med(|p| p.transmission_rate),
            med(|p| p.rms_tracking_error),
            med(|p| p.max_tracking_error_settled)
        );
    }
    s
}

/// The curves: per loss model, the median over seeds (line) and every
/// seed (points) of the settled and rms tracking errors (log10) and of the
/// follower transmission rate, against the loss rate.
pub fn figure(points: &[Point], scenario: &str, seeds: u64, burst: f64) -> crate::plot::Figure {
    use crate::plot::{Figure, Panel, Series, Style};
    use plotters::style::RGBColor;
    let models = [
        (
            LossModel::Bernoulli,
            "Bernoulli loss",
            RGBColor(31, 119, 180),
        ),
        (
            LossModel::Burst,
            "Gilbert-Elliott bursts",
            RGBColor(214, 39, 40),
        ),
    ];
    let metric = |f: fn(&Point) -> f64, log: bool| {
        let mut series = Vec::new();
        for (m, label, color) in models {
            let sel: Vec<&Point> = points.iter().filter(|p| p.model == m).collect();
            let tr = |v: f64| if log { v.max(1e-12).log10() } else { v };
            let mut losses: Vec<f64> = sel.iter().map(|p| p.loss).collect();
            losses.sort_by(|a, b| a.total_cmp(b));
            losses.dedup();
            let med: Vec<(f64, f64)> = losses
                .iter()
                .map(|&l| {
                    let v = median(sel.iter().filter(|p| p.loss == l).map(|p| f(p)).collect());
                    (100.0 * l, tr(v))
                })
                .collect();
            series.push(Series {
                label: Some(format!("{label}, median")),
                color,
                style: Style::Line {
                    width: 2,
                    dashed: false,
                },
                points: med,
            });
            series.push(Series {
                label: Some(format!("{label}, each seed")),
                color,
                style: Style::Points {
                    size: 3,
                    cross: m == LossModel::Burst,
                },
                points: sel.iter().map(|p| (100.0 * p.loss, tr(f(p)))).collect(),
            });
        }
        series
    };
    let panel = |title: &str, y: &str, series| Panel {
        title: title.into(),
        x_label: "packet loss rate (%)".into(),
        y_label: y.into(),
        series,
        ..Panel::default()
    };
    Figure {
        file: "sweep".into(),
        title: format!("{scenario}: the closed loop against packet loss"),
        subtitle: format!(
            "{seeds} seeds per point; bursts of mean length {burst} packets (Gilbert-Elliott) at the same mean loss"
        ),
        caption: "Tracking error after settling and over the run (log10), and follower transmissions, against the loss rate.".into(),
        panels: vec![
            panel(
                "max ||x_i - x_0|| after settling (log10)",
                "log10 max error",
                metric(|p| p.max_tracking_error_settled, true),
            ),
            panel(
                "rms ||x_i - x_0|| over the run (log10)",
                "log10 rms error",
                metric(|p| p.rms_tracking_error, true),
            ),
            panel(
                "follower transmissions (% of follower-steps)",
                "transmissions (%)",
                metric(|p| 100.0 * p.transmission_rate, false),
            ),
        ],
        grid: (3, 1),
        shared_legend: true,
    }
}

pub fn run(a: SweepArgs) -> ExitCode {
    let points = match sweep(&a) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if let Err(e) = std::fs::create_dir_all(&a.out) {
        eprintln!("error: cannot create {}: {e}", a.out.display());
        return ExitCode::from(1);
    }
    let mut csv = String::from("model,loss,seed,dropped_rate,transmission_rate,rms_tracking_error,max_tracking_error_settled,stale_or_duplicate_controls\n");
    for p in &points {
        let _ = writeln!(
            csv,
            "{},{:?},{},{:?},{:?},{:?},{:?},{}",
            p.model.name(),
            p.loss,
            p.seed,
            p.dropped_rate,
            p.transmission_rate,
            p.rms_tracking_error,
            p.max_tracking_error_settled,
            p.stale_or_duplicate
        );
    }
    let md = table(&points);
    let write = std::fs::write(a.out.join("sweep.csv"), csv)
        .and_then(|_| std::fs::write(a.out.join("sweep.md"), &md));
    if let Err(e) = write {
        eprintln!("error: cannot write into {}: {e}", a.out.display());
        return ExitCode::from(1);
    }
    let name = a
        .scenario
        .scenario
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let fig = figure(&points, &name, a.seeds.max(1), a.burst_length);
    if let Err(e) = crate::plot::render(&fig, &a.out, (1200, 1000)) {
        eprintln!("error: {e}");
        return ExitCode::from(1);
    }
    if !a.quiet {
        print!("{md}");
        println!(
            "wrote {}/sweep.csv, sweep.md, sweep.png, sweep.svg",
            a.out.display()
        );
    }
    ExitCode::SUCCESS
}
