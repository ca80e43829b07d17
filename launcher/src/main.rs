//! `ftc`: run, benchmark, launch over DDS, sweep, plot and report ftc-mas
//! scenarios. Exit codes: 0 success, 1 run-time failure (I/O), 2 bad
//! input (usage, scenario, parameters), 3 the loop diverged (the run ended early).

mod bench;
mod bench_scale;
mod collect;
mod export_bag;
mod host;
mod keystore;
mod launch;
mod plot;
mod report;
mod scenario_gen;
mod stability;
mod sweep;
mod workers;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use ftc_params::{parse_overrides, ParamError, ParamFile, ParamMap, ParamValue, Scenario};

#[derive(Parser)]
#[command(
    name = "ftc",
    version,
    about = "Event-triggered, fault-tolerant, delay-compensated consensus control (ftc-mas)"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a scenario in-process, in lockstep (the reference simulation).
    Sim(SimArgs),
    /// Benchmark the reference simulation on a ring of followers.
    Bench(bench::BenchArgs),
    /// Benchmark the graph over DDS: lockstep steps/s (processes, container), relay latency;
    /// --scale: realtime runs of N followers per grouping.
    BenchDds(bench::DdsBenchArgs),
    /// Run the scenario as a ROS 2 graph over DDS (a process per node or per agent, or one container).
    Launch(launch::LaunchArgs),
    /// Run several suite nodes in one process on one DDS participant (`--node BINARY ARGS`, repeated).
    Host(host::HostArgs),
    /// The closed loop against packet loss (Bernoulli and bursts), over seeds.
    Sweep(sweep::SweepArgs),
    /// Print the table of topics (name, type, QoS, publishers, subscribers).
    Topics,
    /// Check a scenario file and print what loading computed.
    Check(CheckArgs),
    /// Write a validated scenario as JSON (matrices, c, M1, B^+ E, ...).
    Export(ExportArgs),
    /// Design gains K and Lbar (LQR and its dual) for a file's system.* matrices.
    Design(DesignArgs),
    /// Draw the paper's Figures 3-12 (PNG and SVG) from a run directory.
    Plot(plot::PlotArgs),
    /// Run a scenario and its ablations, draw every figure, write report.md.
    Report(report::ReportArgs),
    /// The networked loop's certified radius against c and tau_bar.
    Stability(stability::StabilityArgs),
    /// Generate a scenario file: a base file's system and gains on a topology family of N followers.
    Scenario(scenario_gen::ScenarioGenArgs),
    /// Write an SROS2 keystore for the scenario's graph (a CA, an enclave per node, signed
    /// governance and permissions as tight as the topic table), with the openssl tool.
    Keystore(keystore::KeystoreArgs),
}

#[derive(Args)]
struct ExportArgs {
    /// A scenario file (with --json), or a bag directory (with --csv).
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Write the validated scenario as JSON to this file.
    #[arg(long, conflicts_with = "csv", required_unless_present = "csv")]
    json: Option<PathBuf>,
    /// Write every topic of the bag as CSV into this directory.
    #[arg(long)]
    csv: Option<PathBuf>,
}

#[derive(Args)]
struct DesignArgs {
    /// A parameter file with system.n, m, p, qa, qs and system.A, B, C, E, F.
    file: PathBuf,
    /// Also design K and c for the networked loop: the file must be a whole
    /// scenario (topology, network.tau_bar; gains optional); prints the
    /// certified network radius before (the file's gains, c = auto) and after.
    #[arg(long)]
    network: bool,
}

/// Options shared by every command that loads a scenario.
#[derive(Args, Clone, Debug)]
pub struct ScenarioArgs {
    /// The scenario: a ROS 2 parameter file (see docs/params.md).
    pub scenario: PathBuf,
    /// Override the number of steps.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Ablation: no fault-tolerant term -B^+ E f_a_hat.
    #[arg(long)]
    pub no_ftc: bool,
    /// Ablation: the agent applies U[0] instead of U[min(k - k*, tau_bar)].
    #[arg(long)]
    pub no_delay_comp: bool,
    /// Ablation: the controller uses held values (eq. 13) without prediction.
    #[arg(long)]
    pub no_prediction: bool,
    /// Trigger law for every agent: periodic, paper or predictive.
    #[arg(long, value_parser = ["periodic", "paper", "predictive"])]
    pub trigger: Option<String>,
    /// Override any scenario parameter: -p name:=value (repeatable).
    #[arg(short = 'p', long = "param", value_name = "NAME:=VALUE")]
    pub params: Vec<String>,
}

impl ScenarioArgs {
    /// The `-p` overrides plus the ablation flags, as parameters.
    pub fn overrides(&self) -> Result<ParamMap, ParamError> {
        let mut o = parse_overrides(self.params.iter().map(|s| s.as_str()))?;
        if let Some(s) = self.steps {
            o.insert("steps".into(), ParamValue::Integer(s as i64));
        }
        if self.no_ftc {
            o.insert("control.ftc".into(), ParamValue::Bool(false));
        }
        if self.no_delay_comp {
            o.insert("control.delay_compensation".into(), ParamValue::Bool(false));
        }
        if self.no_prediction {
            o.insert("control.prediction".into(), ParamValue::Bool(false));
        }
        if let Some(t) = &self.trigger {
            o.insert("trigger.law".into(), ParamValue::String(t.clone()));
        }
        Ok(o)
    }

    pub fn load(&self) -> Result<Scenario, ParamError> {
        let file = ParamFile::load(&self.scenario)?;
        Scenario::from_file(&file, &self.overrides()?)
    }

    /// `load` with `allow_unstable: true`: for commands that study
    /// unstable loops rather than run them.
    pub fn load_unchecked(&self) -> Result<Scenario, ParamError> {
        let file = ParamFile::load(&self.scenario)?;
        let mut o = self.overrides()?;
        o.insert("allow_unstable".into(), ParamValue::Bool(true));
        Scenario::from_file(&file, &o)
    }
}

#[derive(Args)]
struct SimArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Output directory (trajectory.csv, packets.csv, summary.json).
    #[arg(long)]
    out: PathBuf,
    /// Print nothing but errors.
    #[arg(long, short)]
    quiet: bool,
    /// Also draw the run's figures into OUT/figures (see `ftc plot`).
    #[arg(long)]
    plot: bool,
}

#[derive(Args)]
struct CheckArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
}

pub(crate) fn fail_input(e: impl std::fmt::Display) -> ExitCode {
    eprintln!("error: {e}");
    ExitCode::from(2)
}

fn cmd_sim(a: SimArgs) -> ExitCode {
    let sc = match a.scenario.load() {
        Ok(s) => s,
        Err(e) => return fail_input(e),
    };
    if !a.quiet {
        eprintln!("{}", sc.coupling_note());
    }
    let mut rec = ftc_sim::output::CsvRecorder::new(&sc.dims);
    let summary = {
        let mut sim = ftc_sim::build(&sc, &mut rec);
        // Long runs show a progress bar (on a terminal, unless --quiet).
        let bar = (!a.quiet && sc.steps * sc.dims.agents() as u64 >= 2_000_000)
            .then(|| progress_bar(sc.steps, "steps"));
        let chunk = (sc.steps / 100).max(1);
        let mut done = 0;
        while done < sc.steps && sim.diverged().is_none() {
            let n = chunk.min(sc.steps - done);
            sim.run_steps(n);
            done += n;
            if let Some(b) = &bar {
                b.set_position(done);
            }
        }
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        sim.summary()
    };
    if !a.quiet {
        for (k, agent, silent, err) in &rec.stalls {
            eprintln!(
                "warning: step {k}: {} has not transmitted for {silent} steps while ||e|| = {err:.4} > eps: the trigger has stalled",
                ftc_params::agent_name(*agent)
            );
        }
    }
    for e in &rec.divergence {
        if !a.quiet || matches!(e, ftc_sim::divergence::Event::Diverged { .. }) {
            eprintln!("{}", e.message(sc.radii.network));
        }
    }
    if let Err(e) = rec.write(&a.out, &summary) {
        eprintln!("error: cannot write {}: {e}", a.out.display());
        return ExitCode::from(1);
    }
    if !a.quiet {
        print!("{}", summary.table());
        println!(
            "wrote {}/trajectory.csv, packets.csv, summary.json",
            a.out.display()
        );
    }
    if a.plot {
        let figs = a.out.join("figures");
        if let Err(e) = plot::plot_run(&a.out, &figs, plot::DEFAULT_SIZE) {
            eprintln!("error: {e}");
            return e.exit_code();
        }
        if !a.quiet {
            println!("wrote {}/*.png, *.svg", figs.display());
        }
    }
    if summary.diverged {
        return ExitCode::from(DIVERGED);
    }
    ExitCode::SUCCESS
}

/// Exit code of a run that diverged (and ended early).
pub const DIVERGED: u8 = 3;

fn cmd_check(a: CheckArgs) -> ExitCode {
    match a.scenario.load() {
        Ok(sc) => {
            println!(
                "{}: ok; {} followers, n = {}, m = {}, p = {}, qa = {}, qs = {}, tau_bar = {}",
                sc.name,
                sc.dims.followers,
                sc.dims.n,
                sc.dims.m,
                sc.dims.p,
                sc.dims.qa,
                sc.dims.qs,
                sc.network.tau_bar
            );
            println!(
                "spectral radii: observer {:.4}, A - BK {:.4}, consensus {:.4}, network {:.4} at {}, network_random {:.4}",
                sc.radii.observer,
                sc.radii.controller,
                sc.radii.consensus,
                sc.radii.network,
                sc.radii.network_pair,
                ftc_sim::certify::network_random(&sc)
            );
            println!("{}", sc.coupling_note());
            ExitCode::SUCCESS
        }
        Err(e) => fail_input(e),
    }
}

fn cmd_design(a: DesignArgs) -> ExitCode {
    let map = match ParamFile::load(&a.file) {
        Ok(f) => f.global(),
        Err(e) => return fail_input(e),
    };
    let d = match ftc_params::design::design_from_map(&map) {
        Ok(d) => d,
        Err(e) => return fail_input(e),
    };
    println!(
        "# LQR (Q = I, R = I): rho(A - B K) = {:.4}",
        d.controller_radius
    );
    println!("K: {}", flat(&d.k_gain));
    println!(
        "# dual LQR on (Abar, Cbar) of eq. (31): rho(Abar - Lbar Cbar) = {:.4}",
        d.observer_radius
    );
    println!("Lbar: {}", flat(&d.lbar));
    if a.network {
        return design_network(map, &d);
    }
    ExitCode::SUCCESS
}

/// A matrix as the flat, row-major list a scenario file takes.
fn flat(m: &nalgebra::DMatrix<f64>) -> String {
    let v: Vec<String> = m.transpose().iter().map(|x| format!("{x:.6}")).collect();
    format!("[{}]", v.join(", "))
}

/// `ftc design --network`: K and c for the networked loop.
fn design_network(mut map: ParamMap, d: &ftc_params::design::Design) -> ExitCode {
    let put = |map: &mut ParamMap, k: &str, m: &nalgebra::DMatrix<f64>| {
        if !map.contains_key(k) {
            let v = m.transpose().iter().copied().collect();
            map.insert(k.to_string(), ParamValue::DoubleArray(v));
        }
    };
    put(&mut map, "gains.K", &d.k_gain);
    if !map.contains_key("gains.L") {
        put(&mut map, "gains.Lbar", &d.lbar);
    }
    map.insert("allow_unstable".into(), ParamValue::Bool(true));
    let sc = match Scenario::from_map(&map) {
        Ok(s) => s,
        Err(e) => return fail_input(e),
    };
    let pairs = ftc_params::netloop::delay_pairs(&sc);
    let obs = sc.radii.observer;
    let nd = ftc_params::design::design_for_network(&sc, &pairs);
    println!(
        "# networked loop, worst over the scenario's delay pairs (observer {obs:.4} included): before (the file's K, c = {}): {:.4} at {}",
        sc.coupling, sc.radii.network, sc.radii.network_pair
    );
    let how = match (nd.q, nd.searched) {
        (Some(q), _) => format!("LQR with Q = {q} I, R = I"),
        (None, true) => "K from a pattern search around the best LQR gain".into(),
        (None, false) => "the file's K".into(),
    };
    println!(
        "# after ({how}, c = {}): {:.4} at {}",
        nd.coupling,
        nd.loop_radius.max(obs),
        nd.pair
    );
    println!("K: {}", flat(&nd.k_gain));
    println!("coupling: {}", nd.coupling);
    ExitCode::SUCCESS
}

/// A progress bar on stderr (hidden when stderr is not a terminal).
pub fn progress_bar(len: u64, what: &str) -> indicatif::ProgressBar {
    let b = indicatif::ProgressBar::new(len);
    if let Ok(style) = indicatif::ProgressStyle::with_template(&format!(
        "{{bar:40}} {{pos}}/{{len}} {what} ({{per_sec}}, eta {{eta}})"
    )) {
        b.set_style(style);
    }
    b
}

fn main() -> ExitCode {
    ftc_params::fpu::flush_subnormals_to_zero();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    match cli.cmd {
        Cmd::Sim(a) => cmd_sim(a),
        Cmd::Bench(a) => bench::run(a),
        Cmd::Check(a) => cmd_check(a),
        Cmd::Launch(a) => launch::run(a),
        Cmd::Host(a) => host::run(a),
        Cmd::Sweep(a) => sweep::run(a),
        Cmd::BenchDds(a) => bench::run_dds(a),
        Cmd::Topics => {
            print!("{}", ftc_rosnode::topics::markdown_table());
            ExitCode::SUCCESS
        }
        Cmd::Design(a) => cmd_design(a),
        Cmd::Plot(a) => plot::run(a),
        Cmd::Report(a) => report::run(a),
        Cmd::Stability(a) => stability::run(a),
        Cmd::Scenario(a) => scenario_gen::run(a),
        Cmd::Keystore(a) => keystore::run(a),
        Cmd::Export(ExportArgs {
            scenario,
            csv: Some(dir),
            ..
        }) => match export_bag::export(&scenario.scenario, &dir) {
            Ok((written, skipped)) => {
                for (t, n) in &written {
                    println!("{t}: {n} rows");
                }
                if !skipped.is_empty() {
                    println!("skipped (types unknown to ftc): {}", skipped.join(", "));
                }
                println!("wrote {} CSV files into {}", written.len(), dir.display());
                ExitCode::SUCCESS
            }
            Err(e) => fail_input(e),
        },
        Cmd::Export(a) => match a.scenario.load() {
            Ok(sc) => {
                let text = serde_json::to_string_pretty(&ftc_sim::export::scenario_json(&sc))
                    .expect("json");
                let json = a.json.expect("clap requires --json or --csv");
                match std::fs::write(&json, text + "\n") {
                    Ok(()) => ExitCode::SUCCESS,
                    Err(e) => {
                        eprintln!("error: cannot write {}: {e}", json.display());
                        ExitCode::from(1)
                    }
                }
            }
            Err(e) => fail_input(e),
        },
    }
}
