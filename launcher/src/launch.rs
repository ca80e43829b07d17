//! `ftc launch`: the whole graph on DDS. Starts every node (its own
//! process, or with `--container` all on one shared participant in this
//! process), waits for discovery, runs the steps (lockstep: advances
//! /clock when every node has finished the step; realtime: each node on
//! its own wall-clock timer), collects what the nodes publish, shuts down
//! cleanly, and writes `trajectory.csv`, `summary.json` and `launch.json`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::Args;
use ftc_msgs::diagnostic_msgs::DiagnosticArray;
use ftc_msgs::ftc_msgs::{
    AgentOutput, AgentState, Estimate, LinkStatsArray, StepDone, TriggerStatus,
};
use ftc_params::{agent_namespace, ParamValue, Scenario};
use ftc_rosnode::host::make_sub as create_subscription;
use ftc_rosnode::setup::{NodeSetup, Role};
use ftc_rosnode::topics::{self, QosClass};
use futures::stream::select_all;
use futures::StreamExt;
use ros2_client::{Context, NodeName, NodeOptions};
use tokio::process::{Child, Command};
use tokio::sync::watch;

use crate::collect::Collector;
use crate::ScenarioArgs;

#[derive(Args)]
pub struct LaunchArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// lockstep: /clock advances when every node has finished the step (the
    /// result equals `ftc sim`); realtime: each node on a wall-clock timer.
    #[arg(long, default_value = "lockstep", value_parser = ["lockstep", "realtime"])]
    pub mode: String,
    /// Realtime period in milliseconds (default: the scenario's sample_time).
    #[arg(long)]
    pub period_ms: Option<f64>,
    /// Output directory (trajectory.csv, summary.json, launch.json, logs/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Restart a node that dies during the run.
    #[arg(long)]
    pub respawn: bool,
    /// Run every node in this process on one shared DDS participant.
    #[arg(long)]
    pub container: bool,
    /// Seconds to wait for every node to come up.
    #[arg(long, default_value_t = 60.0)]
    pub discovery_timeout: f64,
    /// Seconds a lockstep step may take before the run fails.
    #[arg(long, default_value_t = 30.0)]
    pub step_timeout: f64,
    /// Print nothing but errors.
    #[arg(long, short)]
    pub quiet: bool,
    /// Keep a small JSON file with the run's progress (step, restarts) up to date.
    #[arg(long)]
    pub status_file: Option<PathBuf>,
    /// Print the graph (every node, its binary and arguments) as JSON and exit.
    #[arg(long)]
    pub dry_run: bool,
    /// A suite node you run yourself (e.g. a controller written in rclpy):
    /// not started, but waited for (it must publish READY on /ftc/ready).
    #[arg(long, value_name = "FQN")]
    pub external: Vec<String>,
    /// Another node to wait for before step 0 (it must publish READY on /ftc/ready).
    #[arg(long, value_name = "FQN")]
    pub expect_node: Vec<String>,
    /// Realtime: follow the /clock someone else publishes (Gazebo, `ros2 bag play --clock`, rclpy).
    #[arg(long)]
    pub use_sim_time: bool,
    /// With --out: do not run the recorder (by default it writes the bag to DIR/bag/).
    #[arg(long)]
    pub no_record: bool,
    /// The recorder's topics, as regular expression (default: the suite's topics).
    #[arg(long, value_name = "REGEX")]
    pub record_regex: Option<String>,
    /// Milliseconds between starting two node processes. Fast DDS
    /// participants that already exist (`ros2 topic echo`, the ros2 daemon,
    /// rqt) miss some endpoints of RustDDS participants that all start in
    /// the same instant; 100 ms apart they see all of them. 0: all at once.
    #[arg(long, default_value_t = 100)]
    pub stagger_ms: u64,
    /// With --out: also draw the run's figures into OUT/figures (see `ftc plot`).
    #[arg(long)]
    pub plot: bool,
}

/// The launcher's own node (coordinator and collector).
pub const COLLECTOR: &str = "/ftc_launch";

/// One node of the graph and its command line.
#[derive(Debug, Clone)]
pub struct NodeSpec {
    pub role: Role,
    pub fqn: String,
    pub args: Vec<String>,
}

impl NodeSpec {
    pub fn binary(&self) -> &'static str {
        match self.role {
            Role::Agent => "agent_node",
            Role::Observer => "observer_node",
            Role::Controller => "controller_node",
            Role::Netsim => "netsim_node",
            Role::Recorder => "recorder_node",
        }
    }
}

/// Every node of the scenario's graph, with the arguments the launcher
/// gives it (the same in processes and in the container).
pub fn graph(
    sc: &Scenario,
    scenario_file: &Path,
    params: &[String],
    mode: &str,
    period_ms: f64,
    start_ns: Option<u64>,
) -> Vec<NodeSpec> {
    let mut common: Vec<String> = vec![
        "-p".into(),
        format!("mode:={mode}"),
        "-p".into(),
        format!("period_ms:={period_ms:?}"),
    ];
    if let Some(t) = start_ns {
        common.extend(["-p".to_string(), format!("start_time_ns:={t}")]);
    }
    for p in params {
        common.extend(["-p".to_string(), p.clone()]);
    }
    let mut out = Vec::new();
    let mk = |role: Role, agent: Option<usize>| {
        let mut args = vec![
            "--ros-args".to_string(),
            "--params-file".to_string(),
            scenario_file.display().to_string(),
        ];
        let fqn = match agent {
            Some(i) => {
                args.extend([
                    "-r".into(),
                    format!("__ns:={}", agent_namespace(i)),
                    "-p".into(),
                    format!("agent:={i}"),
                ]);
                format!("{}/{}", agent_namespace(i), role.default_name())
            }
            None => format!("/{}", role.default_name()),
        };
        args.extend(common.iter().cloned());
        NodeSpec { role, fqn, args }
    };
    out.push(mk(Role::Netsim, None));
    for i in 0..sc.dims.agents() {
        out.push(mk(Role::Agent, Some(i)));
        out.push(mk(Role::Observer, Some(i)));
        if i > 0 {
            out.push(mk(Role::Controller, Some(i)));
        }
    }
    out
}

fn node_fn(role: Role) -> ftc_rosnode::run::NodeFn {
    match role {
        Role::Agent => agent_node::node::run,
        Role::Observer => observer_node::node::run,
        Role::Controller => controller_node::node::run,
        Role::Netsim => netsim_node::node::run,
        Role::Recorder => recorder_node::node::run,
    }
}

/// The directory the node binaries are in: next to this executable.
fn bin_dir() -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| format!("cannot find this executable: {e}"))?;
    let dir = exe.parent().ok_or("executable has no directory")?;
    // Test binaries live in target/<profile>/deps.
    if dir.ends_with("deps") {
        return Ok(dir.parent().unwrap_or(dir).to_path_buf());
    }
    Ok(dir.to_path_buf())
}

struct Proc {
    spec: NodeSpec,
    agent: Option<usize>,
    child: Option<Child>,
    restarts: u32,
    exit: Option<std::process::ExitStatus>,
}

fn spawn(
    spec: &NodeSpec,
    bins: &Path,
    logs: Option<&Path>,
    realtime: bool,
) -> Result<Child, String> {
    let path = bins.join(spec.binary());
    if !path.exists() {
        return Err(format!(
            "node binary {} not found (build it: cargo build --release --workspace)",
            path.display()
        ));
    }
    let mut cmd = Command::new(&path);
    cmd.args(&spec.args)
        .stdin(std::process::Stdio::null())
        .kill_on_drop(true);
    if let Some(dir) = logs {
        let name = spec.fqn.trim_start_matches('/').replace('/', ".");
        let f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(dir.join(format!("{name}.log")))
            .map_err(|e| format!("cannot open the log of {}: {e}", spec.fqn))?;
        let f2 = f.try_clone().map_err(|e| e.to_string())?;
        cmd.stdout(f).stderr(f2);
    }
    let nice = match (realtime, spec.role) {
        (false, _) => None,
        (true, Role::Recorder) => Some(RECORDER_NICE),
        (true, _) => Some(CONTROL_NICE),
    };
    if let Some(n) = nice {
        // SAFETY: runs in the child between fork and exec; setpriority(2)
        // is async-signal-safe and touches no memory. PRIO_PROCESS = 0,
        // who = 0: the child itself, before it starts any thread (its
        // threads inherit it). A refusal (EPERM for a negative value
        // without privilege) leaves the normal priority.
        unsafe {
            cmd.pre_exec(move || {
                libc_setpriority(0, 0, n);
                Ok(())
            });
        }
    }
    cmd.spawn()
        .map_err(|e| format!("cannot start {}: {e}", path.display()))
}

fn signal(child: &Child, sig: i32) {
    if let Some(pid) = child.id() {
        // SAFETY: kill(2) on a child we started; no memory is touched.
        unsafe {
            libc_kill(pid as i32, sig);
        }
    }
}

extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
    #[link_name = "setpriority"]
    fn libc_setpriority(which: i32, who: u32, prio: i32) -> i32;
}

/// Realtime: nice values of the recorder (logging must never delay the
/// control loop: an agent that wakes half a period late misses its step)
/// and of the control nodes (agents, observers, controllers, relay; raised
/// only where the user may, e.g. as root).
pub const RECORDER_NICE: i32 = 10;
pub const CONTROL_NICE: i32 = -5;

const SIGINT: i32 = 2;
const SIGKILL: i32 = 9;

/// Runs `ftc launch`.
pub fn run(a: LaunchArgs) -> ExitCode {
    let sc = match a.scenario.load() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if let Some(p) = a.period_ms {
        if !(p > 0.0 && p.is_finite()) {
            eprintln!("error: --period-ms {p} must be a number > 0");
            return ExitCode::from(2);
        }
    }
    if a.plot && a.out.is_none() {
        eprintln!("error: --plot needs --out DIR");
        return ExitCode::from(2);
    }
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::from(1);
        }
    };
    let local = tokio::task::LocalSet::new();
    match rt.block_on(local.run_until(launch(a, sc))) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}

/// The `-p` arguments every node gets: the user's, and the ablation flags.
fn node_params(a: &ScenarioArgs) -> Result<Vec<String>, String> {
    let o = a.overrides().map_err(|e| e.to_string())?;
    Ok(o.iter()
        .map(|(k, v)| format!("{k}:={}", cli_value(v)))
        .collect())
}

fn cli_value(v: &ParamValue) -> String {
    match v {
        ParamValue::String(s) => s.clone(),
        other => other.to_string(),
    }
}

async fn launch(a: LaunchArgs, sc: Scenario) -> Result<ExitCode, String> {
    let t_start = Instant::now();
    let realtime = a.mode == "realtime";
    let period_ms = a.period_ms.unwrap_or(sc.sample_time * 1000.0);
    let scenario_file = std::fs::canonicalize(&a.scenario.scenario)
        .map_err(|e| format!("{}: {e}", a.scenario.scenario.display()))?;
    let mut params = node_params(&a.scenario)?;
    if a.use_sim_time {
        if !realtime {
            return Err("--use-sim-time needs --mode realtime".into());
        }
        params.push("use_sim_time:=true".into());
    }
    let mut waits: Vec<String> = a.expect_node.clone();
    let record = a.out.is_some() && !a.no_record && !a.dry_run;
    if record {
        waits.push("/recorder".to_string());
    }
    let provisional = graph(&sc, &scenario_file, &params, &a.mode, period_ms, None);
    let n_nodes = provisional.len();
    // Realtime: step 0 starts once every node has had time to come up.
    let start_ns = (realtime && !a.dry_run).then(|| {
        ftc_rosnode::time::wall_ns()
            + 2_000_000_000
            + (100 + a.stagger_ms) * 1_000_000 * n_nodes as u64
    });
    let mut specs = graph(&sc, &scenario_file, &params, &a.mode, period_ms, start_ns);
    if record {
        let dir = a.out.as_ref().expect("record needs --out").join("bag");
        if dir.exists() {
            std::fs::remove_dir_all(&dir)
                .map_err(|e| format!("cannot clear {}: {e}", dir.display()))?;
        }
        let dir = std::fs::canonicalize(a.out.as_ref().expect("out"))
            .unwrap_or_else(|_| a.out.clone().expect("out"))
            .join("bag");
        let mut args = vec![
            "--ros-args".to_string(),
            "--params-file".to_string(),
            scenario_file.display().to_string(),
            "-p".to_string(),
            format!("output_dir:={}", dir.display()),
        ];
        if let Some(r) = &a.record_regex {
            args.extend(["-p".to_string(), format!("record_regex:={r}")]);
        }
        for p in &params {
            args.extend(["-p".to_string(), p.clone()]);
        }
        specs.push(NodeSpec {
            role: Role::Recorder,
            fqn: "/recorder".to_string(),
            args,
        });
    }
    for e in &a.external {
        if !specs.iter().any(|s| &s.fqn == e) {
            return Err(format!("--external {e}: the graph has no such node"));
        }
    }
    if !waits.is_empty() {
        let list = format!(
            "[{}]",
            waits
                .iter()
                .map(|w| format!("'{w}'"))
                .collect::<Vec<_>>()
                .join(", ")
        );
        for s in specs.iter_mut().filter(|s| s.role == Role::Netsim) {
            s.args
                .extend(["-p".to_string(), format!("expected_nodes:={list}")]);
        }
    }
    if a.dry_run {
        let v: Vec<serde_json::Value> = specs
            .iter()
            .map(|s| serde_json::json!({"fqn": s.fqn, "binary": s.binary(), "args": s.args}))
            .collect();
        println!("{}", serde_json::to_string_pretty(&v).expect("json"));
        return Ok(ExitCode::SUCCESS);
    }
    // Lockstep: the relay lets this launcher's collector fall at most a
    // window of steps behind (it reports complete steps on /ftc/step_done),
    // so no row can fall out of the writers' history. Not in the dry-run
    // graph: a graph started by someone else has no collector.
    if !realtime {
        for s in specs.iter_mut().filter(|s| s.role == Role::Netsim) {
            s.args
                .extend(["-p".to_string(), format!("collector:={COLLECTOR}")]);
        }
    }
    // Check every node's arguments here, so a bad one fails before anything starts.
    for s in &specs {
        NodeSetup::from_args(s.role, s.args.clone()).map_err(|e| format!("{}: {e}", s.fqn))?;
    }
    let logs = match &a.out {
        Some(d) => {
            let l = d.join("logs");
            let _ = std::fs::remove_dir_all(&l);
            std::fs::create_dir_all(&l)
                .map_err(|e| format!("cannot create {}: {e}", l.display()))?;
            Some(l)
        }
        None => None,
    };

    // The container: intra-process transport between its nodes (and the
    // collector); DDS still carries everything to readers outside.
    if a.container {
        if !a.external.is_empty() {
            return Err(
                "--external is not supported with --container (its nodes talk in-process)".into(),
            );
        }
        ftc_rosnode::bus::enable(false);
    }
    // The launcher's own node: coordinator and collector.
    let ctx = ftc_rosnode::context()?;
    if a.container {
        ftc_rosnode::bus::set_participant(ctx.domain_participant());
    }
    let mut node = ctx
        .new_node(
            NodeName::new("/", COLLECTOR.trim_start_matches('/')).map_err(|e| e.to_string())?,
            NodeOptions::new()
                .enable_rosout(true)
                .sim_time_reader(false),
        )
        .map_err(|e| format!("cannot create the launcher node: {e:?}"))?;
    let ready_sub = create_subscription::<StepDone>(&mut node, topics::READY, QosClass::Step)?;
    let collected_pub = if realtime {
        None
    } else {
        Some(ftc_rosnode::host::make_pub::<StepDone>(
            &mut node,
            topics::STEP_DONE,
            QosClass::Step,
        )?)
    };
    let mut collected_reported: u64 = 0;
    let mut collected_counters = ftc_rosnode::diag::Counters::default();
    let mut collected_at = Instant::now();
    let closed_sub =
        create_subscription::<StepDone>(&mut node, topics::STEP_CLOSED, QosClass::Step)?;
    let stats_sub =
        create_subscription::<LinkStatsArray>(&mut node, topics::LINK_STATS, QosClass::Step)?;
    let diag_sub = create_subscription::<DiagnosticArray>(
        &mut node,
        topics::DIAGNOSTICS,
        QosClass::Diagnostics,
    )?;
    let mut state_subs = Vec::new();
    let mut output_subs = Vec::new();
    let mut est_subs = Vec::new();
    let mut trig_subs = Vec::new();
    for i in 0..sc.dims.agents() {
        let ns = agent_namespace(i);
        state_subs.push(create_subscription::<AgentState>(
            &mut node,
            &format!("{ns}/{}", topics::STATE),
            QosClass::Step,
        )?);
        output_subs.push(create_subscription::<AgentOutput>(
            &mut node,
            &format!("{ns}/{}", topics::OUTPUT),
            QosClass::Step,
        )?);
        est_subs.push(create_subscription::<Estimate>(
            &mut node,
            &format!("{ns}/{}", topics::ESTIMATE),
            QosClass::Step,
        )?);
        trig_subs.push(create_subscription::<TriggerStatus>(
            &mut node,
            &format!("{ns}/{}", topics::TRIGGER),
            QosClass::Step,
        )?);
    }
    let spinner = node.spinner().map_err(|e| format!("{e:?}"))?;
    tokio::spawn(async move {
        let _ = spinner.spin().await;
    });

    // Start the nodes.
    let (stop_tx, stop_rx) = watch::channel(false);
    let mut procs: Vec<Proc> = Vec::new();
    let bins = bin_dir()?;
    let mut container_tasks: Vec<(NodeSpec, tokio::task::JoinHandle<Result<(), String>>)> =
        Vec::new();
    let start_container_node = |s: &NodeSpec,
                                ctx: &Context,
                                stop: &watch::Receiver<bool>|
     -> Result<tokio::task::JoinHandle<Result<(), String>>, String> {
        let setup =
            NodeSetup::from_args(s.role, s.args.clone()).map_err(|e| format!("{}: {e}", s.fqn))?;
        let fut = node_fn(s.role)(ctx.clone(), setup, stop.clone());
        Ok(tokio::task::spawn_local(ftc_rosnode::run::flushed(
            fut,
            ftc_rosnode::run::FLUSH_WAIT,
        )))
    };
    for s in specs.iter().filter(|s| !a.external.contains(&s.fqn)) {
        if a.container {
            container_tasks.push((s.clone(), start_container_node(s, &ctx, &stop_rx)?));
        } else {
            if a.stagger_ms > 0 && !procs.is_empty() {
                tokio::time::sleep(Duration::from_millis(a.stagger_ms)).await;
            }
            let child = spawn(s, &bins, logs.as_deref(), realtime)?;
            let agent = NodeSetup::from_args(s.role, s.args.clone())
                .ok()
                .and_then(|x| x.agent);
            procs.push(Proc {
                spec: s.clone(),
                agent,
                child: Some(child),
                restarts: 0,
                exit: None,
            });
        }
    }
    if !a.quiet {
        eprintln!(
            "launched {} nodes ({}, {} mode{}) in domain {}",
            specs.len(),
            if a.container {
                "one process"
            } else {
                "one process each"
            },
            a.mode,
            if realtime {
                format!(", period {period_ms} ms")
            } else {
                String::new()
            },
            ftc_rosnode::domain_id()?
        );
    }

    let mut expected: BTreeSet<String> = specs.iter().map(|s| s.fqn.clone()).collect();
    expected.extend(waits.iter().cloned());
    let mut ready: BTreeSet<String> = BTreeSet::new();
    // Lockstep: the relay closes step k once every observer and controller
    // is done with it (which implies the agents are).
    let mut closed: Option<u64> = None;
    let mut collector = Collector::new(&sc);
    let steps = sc.steps;
    let mut k: Option<u64> = None; // the step /clock shows
    let mut finished_steps = false;
    let mut failure: Option<String> = None;
    let mut last_progress = Instant::now();
    let discovery_deadline = Instant::now() + Duration::from_secs_f64(a.discovery_timeout);
    let mut interrupted = false;

    let ready_stream = ready_sub.stream();
    futures::pin_mut!(ready_stream);
    let closed_stream = closed_sub.stream();
    futures::pin_mut!(closed_stream);
    let stats_stream = stats_sub.stream();
    futures::pin_mut!(stats_stream);
    let diag_stream = diag_sub.stream();
    futures::pin_mut!(diag_stream);
    let states = select_all(
        state_subs
            .iter()
            .enumerate()
            .map(|(i, s)| s.stream().map(move |r| (i, r)).boxed_local()),
    );
    futures::pin_mut!(states);
    let outputs = select_all(
        output_subs
            .iter()
            .enumerate()
            .map(|(i, s)| s.stream().map(move |r| (i, r)).boxed_local()),
    );
    futures::pin_mut!(outputs);
    let ests = select_all(
        est_subs
            .iter()
            .enumerate()
            .map(|(i, s)| s.stream().map(move |r| (i, r)).boxed_local()),
    );
    futures::pin_mut!(ests);
    let trigs = select_all(
        trig_subs
            .iter()
            .enumerate()
            .map(|(i, s)| s.stream().map(move |r| (i, r)).boxed_local()),
    );
    futures::pin_mut!(trigs);
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    let bar = (!a.quiet).then(|| crate::progress_bar(steps, "steps"));
    let ctrl_c = ftc_rosnode::run::wait_for_signal();
    futures::pin_mut!(ctrl_c);
    let rt_clock_start = start_ns;
    let mut step_times: Vec<Duration> = Vec::new();
    let mut run_started: Option<Instant> = None;

    loop {
        // Advance the run as far as it can go.
        if k.is_none() && ready.is_superset(&expected) {
            if !a.quiet {
                eprintln!(
                    "all {} nodes up after {:.1} s",
                    expected.len(),
                    t_start.elapsed().as_secs_f64()
                );
            }
            run_started = Some(Instant::now());
            k = Some(0);
            last_progress = Instant::now();
        }
        // Progress: the relay advances /clock; the launcher follows it.
        if let Some(cur) = k {
            if !realtime && !finished_steps && closed.is_some_and(|c| c >= cur) {
                let c = closed.unwrap_or(cur);
                step_times.push(last_progress.elapsed());
                last_progress = Instant::now();
                if c + 1 < steps {
                    k = Some(c + 1);
                } else {
                    finished_steps = true;
                }
            }
            if a.use_sim_time && !finished_steps {
                // Someone else's /clock drives the run: done when every row is in.
                if collector.missing() == 0 {
                    finished_steps = true;
                    last_progress = Instant::now();
                }
            } else if realtime && !finished_steps {
                let now_step = rt_clock_start.and_then(|t0| {
                    let now = ftc_rosnode::time::wall_ns();
                    (now >= t0).then(|| (now - t0) / (period_ms * 1e6) as u64)
                });
                if let Some(s) = now_step {
                    k = Some(s.max(cur));
                    if s >= steps {
                        finished_steps = true;
                        last_progress = Instant::now();
                    }
                }
            }
        }
        // Lockstep flow control: tell the relay how far the rows are complete.
        if let Some(p) = &collected_pub {
            let n = collector.complete_steps();
            // Every 8 steps (the relay may run 32 ahead), sooner when the
            // run is slow, and again every 200 ms (a lost report must not
            // stall the relay).
            let since = collected_at.elapsed();
            let due = n >= collected_reported + 8
                || (n > collected_reported && since > Duration::from_millis(20))
                || (n > 0 && since > Duration::from_millis(200));
            if due {
                collected_reported = n;
                collected_at = Instant::now();
                let k = n - 1;
                let m = StepDone {
                    header: ftc_msgs::std_msgs::Header::of_step(
                        k,
                        ftc_rosnode::sample_ns(sc.sample_time),
                        "",
                    ),
                    node: COLLECTOR.to_string(),
                    step: k,
                    sent: 0,
                };
                p.publish(&node, &mut collected_counters, m);
            }
        }
        let finals_in = {
            let last = steps.saturating_sub(1);
            let stats_ok = collector.links.as_ref().is_some_and(|l| l.step >= last);
            // The nodes this launcher started report their last step on
            // /diagnostics (the recorder finishes after the nodes are told
            // to stop); nodes run by someone else need only READY.
            let diags_ok = expected
                .iter()
                .filter(|n| {
                    n.as_str() != "/recorder"
                        && !a.external.contains(n)
                        && !a.expect_node.contains(n)
                })
                .all(|n| {
                    collector.diagnostics.get(n).is_some_and(|st| {
                        st.values.iter().any(|kv| {
                            kv.key == "last_step"
                                && kv.value.parse::<u64>().is_ok_and(|v| v >= last)
                        })
                    })
                });
            stats_ok && diags_ok
        };
        if finished_steps && collector.missing() == 0 && finals_in {
            break;
        }
        if failure.is_some() || interrupted {
            break;
        }
        tokio::select! {
            Some(r) = ready_stream.next() => if let Ok((d, _)) = r {
                if d.step == StepDone::READY { ready.insert(d.node); }
            },
            Some(r) = closed_stream.next() => if let Ok((d, _)) = r {
                // Only the relay closes steps, and only steps of the run.
                if d.node == topics::NETSIM && d.step < steps {
                    closed = Some(closed.map_or(d.step, |c: u64| c.max(d.step)));
                } else {
                    collector.rejected += 1;
                }
            },
            Some((i, r)) = states.next() => if let Ok((m, _)) = r { collector.state(i, m) },
            Some((i, r)) = outputs.next() => if let Ok((m, _)) = r { collector.output(i, m) },
            Some((i, r)) = ests.next() => if let Ok((m, _)) = r { collector.estimate(i, m) },
            Some((i, r)) = trigs.next() => if let Ok((m, _)) = r { collector.trigger(i, m) },
            Some(r) = stats_stream.next() => if let Ok((m, _)) = r {
                if collector.links.as_ref().is_none_or(|l| m.step >= l.step) { collector.links = Some(m); }
            },
            Some(r) = diag_stream.next() => if let Ok((m, _)) = r {
                for st in m.status { collector.diagnostics.insert(st.name.clone(), st); }
            },
            _ = tick.tick() => {
                if let (Some(b), Some(cur)) = (&bar, k) {
                    b.set_position(cur.min(steps));
                }
                if let Some(f) = &a.status_file {
                    let st = serde_json::json!({
                        "ready": ready.len(),
                        "nodes": expected.len(),
                        "step": k,
                        "closed": closed,
                        "rows_missing": collector.missing(),
                        "restarts": procs.iter().map(|p| p.restarts).sum::<u32>(),
                        "pids": procs.iter().filter_map(|p| p.child.as_ref().and_then(|c| c.id()).map(|id| (p.spec.fqn.clone(), id))).collect::<BTreeMap<_, _>>(),
                    });
                    let tmp = f.with_extension("tmp");
                    if std::fs::write(&tmp, st.to_string()).is_ok() {
                        let _ = std::fs::rename(&tmp, f);
                    }
                }
                // Children: respawn or fail.
                for p in &mut procs {
                    if let Some(c) = p.child.as_mut() {
                        if let Ok(Some(status)) = c.try_wait() {
                            p.child = None;
                            p.exit = Some(status);
                            let early = !finished_steps || !status.success();
                            if early && a.respawn && !finished_steps {
                                p.restarts += 1;
                                if !a.quiet {
                                    eprintln!("{} exited ({status}); restarting it (restart {})", p.spec.fqn, p.restarts);
                                }
                                // Continue exactly where the dead process stopped.
                                let mut again = p.spec.clone();
                                let resume = collector.resume_args(p.spec.role, p.agent, closed);
                                if !a.quiet && !resume.is_empty() {
                                    eprintln!("{} resumes after step {}", p.spec.fqn, resume[1].split(":=").nth(1).unwrap_or("?"));
                                }
                                again.args.extend(resume);
                                match spawn(&again, &bins, logs.as_deref(), realtime) {
                                    Ok(c) => { p.child = Some(c); p.exit = None; }
                                    Err(e) => failure = Some(e),
                                }
                            } else if early && !status.success() {
                                failure = Some(format!("{} failed ({status})", p.spec.fqn));
                            }
                        }
                    }
                }
                for (spec, h) in &mut container_tasks {
                    if h.is_finished() && !finished_steps {
                        let res = futures::FutureExt::now_or_never(&mut *h);
                        let msg = match res {
                            Some(Ok(Ok(()))) => format!("{} stopped early", spec.fqn),
                            Some(Ok(Err(e))) => format!("{} failed: {e}", spec.fqn),
                            Some(Err(e)) => format!("{} panicked: {e}", spec.fqn),
                            None => continue,
                        };
                        if a.respawn {
                            if !a.quiet { eprintln!("{msg}; restarting it"); }
                            *h = start_container_node(spec, &ctx, &stop_rx)?;
                        } else {
                            failure = Some(msg);
                        }
                    }
                }
                if k.is_none() && Instant::now() > discovery_deadline {
                    let missing: Vec<&String> = expected.difference(&ready).collect();
                    let mut msg = format!("nodes not up after {} s: {missing:?}", a.discovery_timeout);
                    // What those nodes said, so the cause is in the error.
                    if let Some(dir) = &logs {
                        for fqn in &missing {
                            let name = fqn.trim_start_matches('/').replace('/', ".");
                            if let Ok(text) = std::fs::read_to_string(dir.join(format!("{name}.log"))) {
                                let lines: Vec<&str> = text.lines().filter(|l| !l.contains("Inconsistent topic update")).collect();
                                let tail = lines[lines.len().saturating_sub(8)..].join("\n  ");
                                msg.push_str(&format!("\n{fqn} log (last lines):\n  {tail}"));
                            }
                        }
                    }
                    failure = Some(msg);
                }
                if !realtime && k.is_some() && !finished_steps && last_progress.elapsed() > Duration::from_secs_f64(a.step_timeout) {
                    let cur = k.unwrap_or(0);
                    let late: Vec<String> = collector.late_nodes(cur);
                    failure = Some(format!("step {cur} not finished after {} s (no row yet from: {late:?})", a.step_timeout));
                }
                if finished_steps && last_progress.elapsed() > Duration::from_secs_f64(a.step_timeout) + Duration::from_secs(if realtime { 5 } else { 0 }) {
                    let what = collector.first_missing().map(|(s, i, w)| format!("{w} of {} at step {s}", ftc_params::agent_name(i))).unwrap_or_else(|| "final statistics".into());
                    failure = Some(format!("run finished but {} rows are missing (first: {what})", collector.missing()));
                }
                if realtime && finished_steps && step_times.is_empty() {
                    step_times.push(Duration::ZERO);
                    last_progress = Instant::now();
                }
            },
            _ = &mut ctrl_c => { interrupted = true; },
        }
    }

    // The run ends with its last step (shutting the nodes down is not part of it).
    let run_time = run_started.map(|t| t.elapsed()).unwrap_or_default();
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    // Shut down: ask nodes to stop, wait, then kill what is left. The
    // recorder goes last, once every publisher has flushed and left.
    let _ = stop_tx.send(true);
    for last in [false, true] {
        let batch = |p: &Proc| (p.spec.role == Role::Recorder) == last;
        for p in procs.iter().filter(|p| batch(p)) {
            if let Some(c) = &p.child {
                signal(c, SIGINT);
            }
        }
        let deadline = Instant::now() + Duration::from_secs(if last { 10 } else { 5 });
        for p in procs.iter_mut().filter(|p| batch(p)) {
            if let Some(c) = p.child.as_mut() {
                let left = deadline.saturating_duration_since(Instant::now());
                match tokio::time::timeout(left, c.wait()).await {
                    Ok(Ok(st)) => p.exit = Some(st),
                    _ => {
                        signal(c, SIGKILL);
                        let _ = c.wait().await;
                    }
                }
            }
        }
    }
    for (_, h) in container_tasks {
        let _ = tokio::time::timeout(Duration::from_secs(5), h).await;
    }
    if interrupted {
        eprintln!("interrupted: nodes stopped");
        return Ok(ExitCode::from(130));
    }
    if let Some(f) = failure {
        return Err(f);
    }
    let (csv, summary) = collector.finish(&sc);
    // Counters as numbers (`"arrivals_accepted": 95`); a value that is not
    // one (`last_step` before the first step: "-") stays text.
    let mut counters: BTreeMap<String, BTreeMap<String, serde_json::Value>> = BTreeMap::new();
    for (name, st) in &collector.diagnostics {
        counters.insert(
            name.clone(),
            st.values
                .iter()
                .map(|kv| {
                    let v = kv.value.parse::<u64>().map_or_else(
                        |_| serde_json::Value::from(kv.value.clone()),
                        serde_json::Value::from,
                    );
                    (kv.key.clone(), v)
                })
                .collect(),
        );
    }
    let deadline_misses: u64 = collector
        .diagnostics
        .values()
        .map(|st| ftc_rosnode::diag::value_of(st, "deadline_misses").unwrap_or(0))
        .sum();
    let rejected: u64 = collector
        .diagnostics
        .values()
        .map(|st| ftc_rosnode::diag::value_of(st, "rejected").unwrap_or(0))
        .sum();
    let launch = serde_json::json!({
        "mode": a.mode,
        "container": a.container,
        "period_ms": period_ms,
        "start_time_ns": rt_clock_start,
        "nodes": specs.len(),
        "steps": steps,
        "run_seconds": run_time.as_secs_f64(),
        "steps_per_second": if run_time.as_secs_f64() > 0.0 { steps as f64 / run_time.as_secs_f64() } else { 0.0 },
        "deadline_misses": deadline_misses,
        "rejected_messages": rejected,
        "collector_rejected": collector.rejected,
        "restarts": procs.iter().map(|p| (p.spec.fqn.clone(), p.restarts)).filter(|(_, r)| *r > 0).collect::<BTreeMap<_, _>>(),
        "node_counters": counters,
    });
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        std::fs::write(dir.join("trajectory.csv"), &csv).map_err(|e| e.to_string())?;
        ftc_sim::output::write_summary(dir, &summary).map_err(|e| e.to_string())?;
        std::fs::write(
            dir.join("launch.json"),
            serde_json::to_string_pretty(&launch).expect("json") + "\n",
        )
        .map_err(|e| e.to_string())?;
    }
    if !a.quiet {
        print!("{}", summary.table());
        println!(
            "{} mode: {} steps in {:.2} s ({:.0} steps/s), {} deadline misses, {} rejected messages",
            a.mode,
            steps,
            run_time.as_secs_f64(),
            launch["steps_per_second"].as_f64().unwrap_or(0.0),
            deadline_misses,
            rejected
        );
        if let Some(d) = &a.out {
            println!(
                "wrote {}/trajectory.csv, summary.json, launch.json, logs/",
                d.display()
            );
        }
    }
    if let (true, Some(dir)) = (a.plot, &a.out) {
        let figs = dir.join("figures");
        if let Err(e) = crate::plot::plot_run(dir, &figs, crate::plot::DEFAULT_SIZE) {
            eprintln!("error: {e}");
            return Ok(e.exit_code());
        }
        if !a.quiet {
            println!("wrote {}/*.png, *.svg", figs.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
