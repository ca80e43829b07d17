//! `ftc launch`: the whole graph on DDS. Starts every node (its own
//! process; with `--group agent` an agent's nodes in one process, `ftc
//! host`; with `--container` all on one shared participant in this
//! process), waits for discovery, runs the steps (lockstep: advances
//! /clock when every node has finished the step; realtime: each node on
//! its own wall-clock timer from the step 0 the relay fixes once every
//! node is up), collects what the nodes publish, shuts down
//! cleanly, and writes `trajectory.csv`, `summary.json` and `launch.json`.
//!
//! One function a phase: [`plan`] (pure: every node and its arguments,
//! what `--dry-run` prints), [`start`] (the launcher's own node, then the
//! nodes), [`Run::run`] (the loop until every row is in: discovery, steps,
//! respawns, flow control, timeouts), [`Nodes::shutdown`], [`outputs`].

use ftc_sim::divergence::{Event, Watch};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::builder::{PossibleValuesParser, TypedValueParser};
use clap::Args;
use ftc_msgs::diagnostic_msgs::DiagnosticArray;
use ftc_msgs::ftc_msgs::{
    AgentOutput, AgentState, Estimate, LinkStatsArray, StepDone, TriggerStatus,
};
use ftc_msgs::rosgraph_msgs::Clock;
use ftc_msgs::RosMsg;
use ftc_params::{agent_namespace, ParamValue, Scenario, CERTIFIED_COUPLING};
use ftc_rosnode::bus::{Pub, Sub};
use ftc_rosnode::host::{make_pub, make_sub, make_sub_keeping};
use ftc_rosnode::setup::{Mode, NodeSetup, Role};
use ftc_rosnode::topics::{self, QosClass};
use futures::stream::select_all;
use futures::StreamExt;
use ros2_client::{Context, Node, NodeName};
use tokio::process::{Child, Command};
use tokio::sync::watch;

use crate::collect::Collector;
use crate::ScenarioArgs;
use ftc_sim::collect::Csv;

#[derive(Args)]
pub struct LaunchArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// lockstep: /clock advances when every node has finished the step (the
    /// result equals `ftc sim`); realtime: each node on a wall-clock timer.
    #[arg(long, default_value = "lockstep", value_parser = mode_parser())]
    pub mode: Mode,
    /// Realtime period in milliseconds (default: the scenario's sample_time).
    #[arg(long)]
    pub period_ms: Option<f64>,
    /// Output directory (trajectory.csv, summary.json, launch.json, logs/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Restart a node that dies during the run.
    #[arg(long)]
    pub respawn: bool,
    /// How nodes share processes: node (one process per node, as `ros2
    /// launch` starts them), agent (one process per agent with its agent,
    /// observer and controller on one DDS participant; the relay, the
    /// recorder and the collector each in their own).
    #[arg(long, value_enum, default_value_t = Grouping::Node)]
    pub group: Grouping,
    /// Run every node in this process on one shared DDS participant.
    #[arg(long, conflicts_with = "group")]
    pub container: bool,
    /// With --container: the agents' nodes (each agent's agent, observer
    /// and controller together) on N worker threads; the relay, the
    /// recorder, the live view and the collector on the launcher's own.
    /// 0: every node on the launcher's thread.
    #[arg(long, value_name = "N", requires = "container")]
    pub threads: Option<usize>,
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
    /// Milliseconds between starting two node processes (default 0: all at
    /// once). Until 2026-12-17 the default was 100: Fast DDS participants
    /// that already existed (`ros2 topic echo`, the ros2 daemon, rqt) had
    /// missed endpoints of RustDDS participants all started in the same
    /// instant; with the RustDDS patches since, an rclpy node started first
    /// sees every endpoint of a graph started at once (README, `ftc launch`).
    #[arg(long, default_value_t = 0)]
    pub stagger_ms: u64,
    /// With --out: also draw the run's figures into OUT/figures (see `ftc plot`).
    #[arg(long)]
    pub plot: bool,
    /// Also run the live view `/foxglove`: a Foxglove WebSocket server of
    /// every suite topic and the derived channels on ADDR (open it in
    /// Foxglove or Lichtblick: ws://ADDR, layout docs/foxglove/ftc.json).
    /// A viewer on this host's cores: run it at idle priority (`chrt
    /// --idle 0 ...`), so that it never delays the graph (README).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = live_node::node::DEFAULT_ADDRESS, value_parser = host_port)]
    pub live: Option<String>,
    /// With --live: step 0 waits until this many clients read every channel,
    /// or read some and have not changed their subscriptions for 0.5 s.
    #[arg(long, value_name = "N", default_value_t = 0, requires = "live")]
    pub live_wait_clients: u32,
    /// DDS Security with this SROS2 keystore (`ftc keystore`): every node
    /// and the launcher authenticated with its own enclave (its full name),
    /// access-controlled and encrypted as the governance says, strategy
    /// Enforce (a node without valid credentials does not start). With
    /// `--group node` only (one participant, one enclave per node).
    #[arg(long, value_name = "KEYSTORE", conflicts_with = "container")]
    pub secure: Option<PathBuf>,
}

/// `--group`: which nodes share a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Grouping {
    /// One process per node.
    Node,
    /// One process per agent (agent, observer, controller).
    Agent,
}

/// `--live ADDR`: HOST:PORT (so that a scenario file after a bare `--live` is not taken for one).
fn host_port(s: &str) -> Result<String, String> {
    match s.rsplit_once(':') {
        Some((host, port)) if !host.is_empty() && port.parse::<u16>().is_ok() => Ok(s.to_string()),
        _ => Err(format!(
            "'{s}' is not HOST:PORT (e.g. 127.0.0.1:8765; a bare --live goes after the scenario)"
        )),
    }
}

/// `--mode`: the names of [`Mode`], parsed into it.
fn mode_parser() -> impl TypedValueParser<Value = Mode> {
    PossibleValuesParser::new([Mode::Lockstep.name(), Mode::Realtime.name()]).map(|s| {
        if s == Mode::Realtime.name() {
            Mode::Realtime
        } else {
            Mode::Lockstep
        }
    })
}

/// The launcher's own node (coordinator and collector).
pub const COLLECTOR: &str = "/ftc_launch";

/// The recorder (started with `--out`, unless `--no-record`).
const RECORDER: &str = "/recorder";

/// The live view (started with `--live`).
pub const LIVE: &str = "/foxglove";

/// One node of the graph and its command line.
#[derive(Debug, Clone)]
pub struct NodeSpec {
    pub role: Role,
    pub fqn: String,
    /// The agent the node belongs to (None: the relay, the recorder).
    pub agent: Option<usize>,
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
            Role::Live => "live_node",
        }
    }
}

/// Every node of the scenario's graph, with the arguments the launcher
/// gives it (the same in processes and in the container).
pub fn graph(
    sc: &Scenario,
    scenario_file: &Path,
    params: &[String],
    mode: Mode,
    period_ms: f64,
) -> Vec<NodeSpec> {
    let mut common: Vec<String> = vec![
        "-p".into(),
        format!("mode:={}", mode.name()),
        "-p".into(),
        format!("period_ms:={period_ms:?}"),
    ];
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
        NodeSpec {
            role,
            fqn,
            agent,
            args,
        }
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

/// The role a node binary runs (`agent_node` -> agent, ...: the inverse
/// of [`NodeSpec::binary`]).
pub fn role_of_binary(b: &str) -> Option<Role> {
    Some(match b {
        "agent_node" => Role::Agent,
        "observer_node" => Role::Observer,
        "controller_node" => Role::Controller,
        "netsim_node" => Role::Netsim,
        "recorder_node" => Role::Recorder,
        "live_node" => Role::Live,
        _ => return None,
    })
}

pub fn node_fn(role: Role) -> ftc_rosnode::run::NodeFn {
    match role {
        Role::Agent => agent_node::node::run,
        Role::Observer => observer_node::node::run,
        Role::Controller => controller_node::node::run,
        Role::Netsim => netsim_node::node::run,
        Role::Recorder => recorder_node::node::run,
        Role::Live => live_node::node::run,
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

/// One process the launcher starts: a node in its own binary, or
/// (`--group agent`) an agent's nodes in `ftc host`.
#[derive(Debug, Clone)]
pub struct ProcSpec {
    /// Its log file is `logs/<name>.log`: the node's name with dots
    /// (`follower_1.agent`), or the agent's (`follower_1`).
    pub name: String,
    pub nodes: Vec<NodeSpec>,
}

impl ProcSpec {
    /// The program (in the binaries' directory) and its arguments.
    pub fn command(&self) -> (&'static str, Vec<String>) {
        match self.nodes.as_slice() {
            [one] => (one.binary(), one.args.clone()),
            many => {
                let mut args = vec!["host".to_string()];
                for n in many {
                    args.extend([crate::host::NODE.to_string(), n.binary().to_string()]);
                    args.extend(n.args.iter().cloned());
                }
                ("ftc", args)
            }
        }
    }

    fn fqns(&self) -> Vec<&str> {
        self.nodes.iter().map(|n| n.fqn.as_str()).collect()
    }

    fn has(&self, role: Role) -> bool {
        self.nodes.iter().any(|n| n.role == role)
    }
}

/// A node's log name: its full name with dots (`follower_1.agent`).
fn log_name(fqn: &str) -> String {
    fqn.trim_start_matches('/').replace('/', ".")
}

/// The processes of a launch: every node but the `--external` ones, alone
/// (`--group node`) or with the other nodes of its agent (`--group agent`).
pub fn processes(specs: &[NodeSpec], group: Grouping, external: &[String]) -> Vec<ProcSpec> {
    let mut out: Vec<(Option<usize>, ProcSpec)> = Vec::new();
    for s in specs.iter().filter(|s| !external.contains(&s.fqn)) {
        // The live view fed by the recorder: in the recorder's process.
        if hosted_by_recorder(s) {
            if let Some(p) = out.iter_mut().find(|(_, p)| p.has(Role::Recorder)) {
                p.1.nodes.push(s.clone());
                continue;
            }
        }
        let key = match group {
            Grouping::Agent => s.agent,
            Grouping::Node => None,
        };
        if let Some(p) = key.and_then(|i| out.iter_mut().find(|(k, _)| *k == Some(i))) {
            p.1.nodes.push(s.clone());
            continue;
        }
        let name = match key {
            Some(i) => ftc_params::agent_name(i),
            None => log_name(&s.fqn),
        };
        out.push((
            key,
            ProcSpec {
                name,
                nodes: vec![s.clone()],
            },
        ));
    }
    out.into_iter()
        .map(|(_, mut p)| {
            if let [one] = p.nodes.as_slice() {
                p.name = log_name(&one.fqn);
            }
            p
        })
        .collect()
}

fn spawn(
    spec: &ProcSpec,
    bins: &Path,
    logs: Option<&Path>,
    realtime: bool,
    keystore: Option<&Path>,
) -> Result<Child, String> {
    let (program, mut args) = spec.command();
    let mut path = bins.join(program);
    if !path.exists() && program != "ftc" {
        // `ftc` installed alone (`cargo install --path launcher`): it runs
        // the node itself, as `ftc host --node BINARY ARGS`.
        path = std::env::current_exe().map_err(|e| format!("cannot find this executable: {e}"))?;
        args = ["host", crate::host::NODE, program]
            .into_iter()
            .map(String::from)
            .chain(args)
            .collect();
    }
    if !path.exists() {
        return Err(format!(
            "node binary {} not found (build it: cargo build --release --workspace)",
            path.display()
        ));
    }
    let mut cmd = Command::new(&path);
    cmd.args(&args)
        .stdin(std::process::Stdio::null())
        .kill_on_drop(true);
    // --secure: the node's own enclave (one node per process).
    if let (Some(ks), [one]) = (keystore, spec.nodes.as_slice()) {
        cmd.envs(ftc_rosnode::security::env_for(ks, &one.fqn));
    }
    if let Some(dir) = logs {
        let f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(dir.join(format!("{}.log", spec.name)))
            .map_err(|e| format!("cannot open the log of {}: {e}", spec.name))?;
        let f2 = f.try_clone().map_err(|e| e.to_string())?;
        cmd.stdout(f).stderr(f2);
    }
    let nice = match (realtime, spec.has(Role::Recorder) || spec.has(Role::Live)) {
        (false, _) => None,
        (true, true) => Some(RECORDER_NICE),
        (true, false) => Some(CONTROL_NICE),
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

/// Realtime: nice values of the recorder and the live view (logging must never delay the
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
    // clap's `requires` does not hold beside --group (which --container
    // conflicts with).
    if a.threads.is_some() && !a.container {
        eprintln!("error: --threads is for --container (its worker threads)");
        return ExitCode::from(2);
    }
    if a.mode == Mode::Realtime {
        // The launcher's own participant (the collector; in a container,
        // every node) at the control nodes' priority: at nice 0 beside 99
        // node processes at nice -5 it got a fraction of a percent of a
        // saturated machine, started the processes slowly and matched
        // their writers late or not at all (README "Scale"). Set here,
        // before the runtime and the DDS threads exist: on Linux the nice
        // value is per thread, and new threads inherit it. A refusal
        // (EPERM without privilege) leaves the normal priority.
        // SAFETY: setpriority(2) on the calling thread; no memory touched.
        unsafe {
            libc_setpriority(0, 0, CONTROL_NICE);
        }
    }
    let rt = match ftc_rosnode::run::runtime() {
        Ok(rt) => rt,
        Err(code) => return code,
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

/// The phases in order: plan, start, run, shut down, outputs.
async fn launch(a: LaunchArgs, sc: Scenario) -> Result<ExitCode, String> {
    let t_start = Instant::now();
    let scenario_file = std::fs::canonicalize(&a.scenario.scenario)
        .map_err(|e| format!("{}: {e}", a.scenario.scenario.display()))?;
    let bag = a.out.as_ref().filter(|_| records(&a)).map(|out| {
        std::fs::canonicalize(out)
            .unwrap_or_else(|_| out.clone())
            .join("bag")
    });
    let plan = plan(&a, &sc, &scenario_file, bag.as_deref())?;
    if a.dry_run {
        let group = (!a.container).then_some(a.group);
        println!("{}", plan.dry_run_json(group, &a.external));
        return Ok(ExitCode::SUCCESS);
    }
    if !a.quiet {
        eprintln!("{}", sc.coupling_note());
    }
    // trajectory.csv is streamed as steps complete: into a partial file,
    // renamed when the run has succeeded, removed otherwise.
    let partial = a.out.as_ref().map(|d| d.join(TRAJECTORY_PARTIAL));
    let csv = match &partial {
        Some(p) => {
            if let Some(dir) = p.parent() {
                std::fs::create_dir_all(dir)
                    .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
            }
            let f = std::fs::File::create(p)
                .map_err(|e| format!("cannot create {}: {e}", p.display()))?;
            Csv::Stream(Box::new(std::io::BufWriter::new(f)))
        }
        None => Csv::Discard,
    };
    let remove_partial = || {
        if let Some(p) = &partial {
            let _ = std::fs::remove_file(p);
        }
    };
    let (launcher, mut nodes) = match start(&a, &sc, &plan).await {
        Ok(x) => x,
        Err(e) => {
            remove_partial();
            return Err(e);
        }
    };
    let mut run = Run::new(&a, &plan, &sc, t_start, csv);
    if let Err(e) = run.run(launcher, &mut nodes).await {
        remove_partial();
        return Err(e);
    }
    // The run ends with its last step (shutting the nodes down is not part of it).
    let run_time = run.started.map(|t| t.elapsed()).unwrap_or_default();
    if let Some(b) = &run.bar {
        b.finish_and_clear();
    }
    nodes.shutdown().await;
    if run.interrupted {
        remove_partial();
        eprintln!("interrupted: nodes stopped");
        return Ok(ExitCode::from(130));
    }
    if let Some(f) = run.failure.take() {
        remove_partial();
        return Err(f);
    }
    let out = outputs(&a, &sc, &plan, &mut run, run_time, &nodes);
    if out.is_err() {
        remove_partial();
    }
    out
}

/// Realtime: how many samples each of the collector's row readers keeps
/// (10 s at 10 ms): how far it may fall behind the writers' timers without
/// losing a row; its window takes rows as far ahead ([`collector_ahead`]).
pub const REALTIME_ROW_DEPTH: usize = 1024;

/// How far past the first step not written the collector takes rows:
/// lockstep, the writers' history and the relay's flow control; realtime,
/// its readers' depth more (one topic may be that far behind another).
pub fn collector_ahead(mode: Mode) -> u64 {
    match mode {
        Mode::Lockstep => ftc_sim::collect::LAUNCH_AHEAD,
        Mode::Realtime => ftc_sim::collect::LAUNCH_AHEAD + REALTIME_ROW_DEPTH as u64,
    }
}

/// trajectory.csv while the run streams it (in --out).
const TRAJECTORY_PARTIAL: &str = "trajectory.csv.partial";

// ---------------------------------------------------------------------------
// Plan

/// Whether this launch runs the recorder (into OUT/bag).
fn records(a: &LaunchArgs) -> bool {
    a.out.is_some() && !a.no_record && !a.dry_run
}

/// What a launch runs, decided before anything starts: every node with
/// its arguments, and whom step 0 waits for.
pub struct Plan {
    pub mode: Mode,
    pub period_ms: f64,
    /// Realtime: the wall-clock time (ns since the Unix epoch) of step 0
    /// when fixed before the launch (`-p start_time_ns:=T`); otherwise the
    /// relay fixes it once every node is READY (`/ftc/start_time`).
    pub start_ns: Option<u64>,
    pub specs: Vec<NodeSpec>,
    /// Every node that must announce READY before step 0: the graph's, the
    /// recorder, the `--expect-node` ones.
    pub expected: BTreeSet<String>,
    /// The nodes whose last step on /diagnostics ends the run: those this
    /// launcher starts, but the recorder (it finishes after the nodes are
    /// told to stop); nodes run by someone else need only READY.
    pub reporters: Vec<String>,
    /// Realtime: the relay waits for the collector's READY too.
    pub collector_ready: bool,
}

impl Plan {
    /// The graph as `--dry-run` prints it: every node, and the process
    /// it runs in (its log name; `group` None: the launcher's, the
    /// container; an `--external` node: none).
    pub fn dry_run_json(&self, group: Option<Grouping>, external: &[String]) -> String {
        let procs = group.map(|g| processes(&self.specs, g, external));
        let v: Vec<serde_json::Value> = self
            .specs
            .iter()
            .map(|s| {
                let process = match &procs {
                    None if external.contains(&s.fqn) => None,
                    None => Some("ftc_launch".to_string()),
                    Some(ps) => ps
                        .iter()
                        .find(|p| p.nodes.iter().any(|n| n.fqn == s.fqn))
                        .map(|p| p.name.clone()),
                };
                serde_json::json!({
                    "fqn": s.fqn,
                    "binary": s.binary(),
                    "args": s.args,
                    "process": process,
                })
            })
            .collect();
        serde_json::to_string_pretty(&v).expect("json")
    }

    fn realtime(&self) -> bool {
        self.mode == Mode::Realtime
    }
}

/// The plan of a launch (pure, but for the fresh run token): `scenario_file`
/// canonical, `bag` the recorder's directory (None: no recorder).
pub fn plan(
    a: &LaunchArgs,
    sc: &Scenario,
    scenario_file: &Path,
    bag: Option<&Path>,
) -> Result<Plan, String> {
    let realtime = a.mode == Mode::Realtime;
    let period_ms = a.period_ms.unwrap_or(sc.sample_time * 1000.0);
    let mut params = node_params(&a.scenario)?;
    if a.use_sim_time {
        if !realtime {
            return Err("--use-sim-time needs --mode realtime".into());
        }
        params.push("use_sim_time:=true".into());
    }
    let mut waits: Vec<String> = a.expect_node.clone();
    if bag.is_some() {
        waits.push(RECORDER.to_string());
    }
    if a.live.is_some() {
        waits.push(LIVE.to_string());
    }
    // Realtime: step 0 is fixed by the relay once every node is READY,
    // unless the user fixed it (`-p start_time_ns:=T`, in `params`).
    let start_ns = match a
        .scenario
        .overrides()
        .map_err(|e| e.to_string())?
        .get("start_time_ns")
    {
        Some(ParamValue::Integer(t)) if realtime && *t > 0 => Some(*t as u64),
        _ => None,
    };
    let mut specs = graph(sc, scenario_file, &params, a.mode, period_ms);
    if let Some(dir) = bag {
        specs.push(recorder_spec(
            scenario_file,
            dir,
            a.record_regex.as_deref(),
            &params,
        ));
    }
    if let Some(addr) = &a.live {
        // Beside a recorder of every suite topic, the live view is hosted
        // in the recorder's process and reads what it reads (no DDS reader
        // of its own); not with --secure (one enclave per participant).
        let beside_recorder = bag.is_some()
            && a.record_regex.is_none()
            && a.secure.is_none()
            && !a.external.iter().any(|e| e == RECORDER || e == LIVE);
        specs.push(live_spec(
            scenario_file,
            addr,
            a.live_wait_clients,
            beside_recorder,
            &params,
        ));
    }
    for e in &a.external {
        if !specs.iter().any(|s| &s.fqn == e) {
            return Err(format!("--external {e}: the graph has no such node"));
        }
    }
    let (relay_args, collector_ready) = relay_args(a, &waits, start_ns);
    for s in specs.iter_mut().filter(|s| s.role == Role::Netsim) {
        for p in &relay_args {
            s.args.extend(["-p".to_string(), p.clone()]);
        }
    }
    stamp_run(a, sc, &mut specs)?;
    let mut expected: BTreeSet<String> = specs.iter().map(|s| s.fqn.clone()).collect();
    expected.extend(waits);
    let reporters = expected
        .iter()
        .filter(|n| {
            n.as_str() != RECORDER
                && n.as_str() != LIVE
                && !a.external.contains(n)
                && !a.expect_node.contains(n)
        })
        .cloned()
        .collect();
    Ok(Plan {
        mode: a.mode,
        period_ms,
        start_ns,
        specs,
        expected,
        reporters,
        collector_ready,
    })
}

/// The relay's `-p` arguments: the nodes its realtime step 0 waits for
/// (`expected_nodes`, with this launcher's collector unless the start is
/// fixed or it is a dry run) and, in lockstep, the collector it lets fall
/// at most a window behind; and whether the collector is awaited.
fn relay_args(a: &LaunchArgs, waits: &[String], start_ns: Option<u64>) -> (Vec<String>, bool) {
    let realtime = a.mode == Mode::Realtime;
    let mut relay_args = Vec::new();
    // Realtime: step 0 also waits for this launcher's collector, which says
    // READY only once each of its row readers has matched its writer and
    // it has seen every node READY: a reader matched after the writers'
    // 64 samples of history had moved past step 0 lost those rows for good
    // (README, "Scale"). Not in the dry-run graph (no collector), nor with
    // a start time fixed by hand (no READY awaited).
    let mut relay_waits = waits.to_vec();
    let collector_ready = realtime && !a.dry_run && start_ns.is_none() && !a.use_sim_time;
    if collector_ready {
        relay_waits.push(COLLECTOR.to_string());
    }
    if !relay_waits.is_empty() {
        let list: Vec<String> = relay_waits.iter().map(|w| format!("'{w}'")).collect();
        relay_args.push(format!("expected_nodes:=[{}]", list.join(", ")));
    }
    // Lockstep: the relay lets this launcher's collector fall at most a
    // window of steps behind (it reports complete steps on /ftc/step_done),
    // so no row can fall out of the writers' history. Not in the dry-run
    // graph: a graph started by someone else has no collector.
    if !realtime && !a.dry_run {
        relay_args.push(format!("collector:={COLLECTOR}"));
    }
    (relay_args, collector_ready)
}

/// What only a launch of this launcher gives its nodes: the run's token
/// and the coupling it certified (neither in the dry-run graph).
fn stamp_run(a: &LaunchArgs, sc: &Scenario, specs: &mut [NodeSpec]) -> Result<(), String> {
    // The run's token (README, "Who may drive an actuator"): the relay
    // writes it in every delivery, agents and controllers refuse any
    // delivery without it. Fresh for every launch, unless given (`-p
    // run_token:=T`, for nodes of one's own); not in the dry-run graph
    // (a graph started by someone else has none).
    let given = a.scenario.overrides().map_err(|e| e.to_string())?;
    if !a.dry_run && !given.contains_key(ftc_rosnode::setup::RUN_TOKEN) {
        let t = fresh_run_token()?;
        for s in specs
            .iter_mut()
            .filter(|s| matches!(s.role, Role::Netsim | Role::Agent | Role::Controller))
        {
            s.args.extend([
                "-p".to_string(),
                format!("{}:={t}", ftc_rosnode::setup::RUN_TOKEN),
            ]);
        }
    }
    // The c this launcher chose and certified (`sc`, loaded once): the
    // nodes it starts take it and do not certify the loop again, each
    // (3N + 3 loads of the same file; minutes at a hundred followers with
    // `auto`). Passed only if it reads back exactly; not in the dry-run
    // graph (nodes started by someone else certify for themselves).
    let c = format!("{:?}", sc.coupling);
    let exact = ParamValue::parse_cli(CERTIFIED_COUPLING, &c)
        .is_ok_and(|v| matches!(v, ParamValue::Double(x) if x.to_bits() == sc.coupling.to_bits()));
    if !a.dry_run && exact {
        for s in specs.iter_mut() {
            s.args
                .extend(["-p".to_string(), format!("{CERTIFIED_COUPLING}:={c}")]);
        }
    }
    Ok(())
}

/// A random run token in 1..=2^63 - 1 (a ROS integer parameter is an
/// i64), from the operating system's generator.
fn fresh_run_token() -> Result<u64, String> {
    let r = getrandom::u64().map_err(|e| format!("cannot draw a run token: {e}"))?;
    Ok((r >> 1).max(1))
}

/// The recorder, writing the bag into `dir`.
fn recorder_spec(
    scenario_file: &Path,
    dir: &Path,
    regex: Option<&str>,
    params: &[String],
) -> NodeSpec {
    let mut own = vec![format!("output_dir:={}", dir.display())];
    if let Some(r) = regex {
        own.push(format!("record_regex:={r}"));
    }
    side_spec(Role::Recorder, RECORDER, scenario_file, &own, params)
}

/// The live view on `addr`, READY once `wait_clients` clients read every
/// channel; `beside_recorder`: fed by the recorder of its process.
fn live_spec(
    scenario_file: &Path,
    addr: &str,
    wait_clients: u32,
    beside_recorder: bool,
    params: &[String],
) -> NodeSpec {
    let mut own = vec![
        format!("live_address:={addr}"),
        format!("live_wait_clients:={wait_clients}"),
    ];
    if beside_recorder {
        own.push(LIVE_FROM_RECORDER.to_string());
    }
    side_spec(Role::Live, LIVE, scenario_file, &own, params)
}

/// The live view's parameter that makes it read the recorder of its process.
const LIVE_FROM_RECORDER: &str = "live_source:=recorder";

/// Whether `s` is the live view fed by the recorder (so in its process).
fn hosted_by_recorder(s: &NodeSpec) -> bool {
    s.role == Role::Live && s.args.iter().any(|a| a == LIVE_FROM_RECORDER)
}

/// A node beside the graph (no agent): the scenario, its own `-p`s, then the common ones.
fn side_spec(
    role: Role,
    fqn: &str,
    scenario_file: &Path,
    own: &[String],
    params: &[String],
) -> NodeSpec {
    let mut args = vec![
        "--ros-args".to_string(),
        "--params-file".to_string(),
        scenario_file.display().to_string(),
    ];
    for p in own.iter().chain(params) {
        args.extend(["-p".to_string(), p.clone()]);
    }
    NodeSpec {
        role,
        fqn: fqn.to_string(),
        agent: None,
        args,
    }
}

// ---------------------------------------------------------------------------
// Start

/// `--secure KEYSTORE`, absolute; refused where one participant would
/// carry several nodes (one enclave each).
fn secure_keystore(a: &LaunchArgs) -> Result<Option<PathBuf>, String> {
    let Some(ks) = &a.secure else { return Ok(None) };
    if a.group != Grouping::Node {
        return Err("--secure needs --group node: a participant has one enclave, and                     --group agent puts three nodes on one"
            .into());
    }
    std::fs::canonicalize(ks)
        .map(Some)
        .map_err(|e| format!("--secure {}: {e}", ks.display()))
}

/// Before anything starts: every enclave the launch needs (each node's
/// and the launcher's) has its credentials, and (with DDS Security built
/// in) they are valid now: dates and signatures
/// (`ftc_rosnode::security::invalid_credentials`); otherwise the error
/// names the enclaves, files and what is wrong.
fn check_credentials(ks: &Path, plan: &Plan, a: &LaunchArgs) -> Result<(), String> {
    let mut bad = Vec::new();
    let nodes = plan.specs.iter().filter(|s| !a.external.contains(&s.fqn));
    for e in nodes.map(|s| s.fqn.as_str()).chain([COLLECTOR]) {
        let dir = ks.join("enclaves").join(e.trim_start_matches('/'));
        let missing = ftc_rosnode::security::missing_files(&dir);
        if !missing.is_empty() {
            bad.push(format!("{e} ({})", missing.join(", ")));
            continue;
        }
        let invalid = ftc_rosnode::security::invalid_credentials(&dir);
        if !invalid.is_empty() {
            bad.push(format!("{e} ({})", invalid.join("; ")));
        }
    }
    if bad.is_empty() {
        Ok(())
    } else {
        Err(format!(
            "--secure {}: no valid credentials for {} enclave(s), nothing started: {}              (make the keystore with `ftc keystore SCENARIO --out {}`)",
            ks.display(),
            bad.len(),
            bad.join("; "),
            ks.display()
        ))
    }
}

/// `--live ADDR` can be listened on: a port in use fails the launch
/// before anything starts (not the live view, later, in the recorder's
/// process).
fn check_live_address(a: &LaunchArgs) -> Result<(), String> {
    match &a.live {
        Some(addr) if !a.external.iter().any(|e| e == LIVE) => std::net::TcpListener::bind(addr)
            .map(drop)
            .map_err(|e| format!("--live {addr}: cannot listen: {e}; nothing started")),
        _ => Ok(()),
    }
}

/// Starts the plan: clears the old bag and logs, checks every node's
/// arguments (so a bad one fails before anything starts), brings up the
/// launcher's own node, then every node of the graph.
async fn start(a: &LaunchArgs, sc: &Scenario, plan: &Plan) -> Result<(Launcher, Nodes), String> {
    check_live_address(a)?;
    if let (true, Some(out)) = (records(a), &a.out) {
        let dir = out.join("bag");
        if dir.exists() {
            std::fs::remove_dir_all(&dir)
                .map_err(|e| format!("cannot clear {}: {e}", dir.display()))?;
        }
    }
    let mut level = log::LevelFilter::Off;
    for s in &plan.specs {
        let setup =
            NodeSetup::from_args(s.role, s.args.clone()).map_err(|e| format!("{}: {e}", s.fqn))?;
        level = level.max(setup.log_level);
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
        // Its nodes log as a node process does into logs/NAME.log (info,
        // or what RUST_LOG says): into logs/container.log; without --out,
        // to standard error where RUST_LOG asks for it.
        match &logs {
            Some(dir) => {
                let f = std::fs::File::create(dir.join("container.log"))
                    .map_err(|e| format!("cannot create {}/container.log: {e}", dir.display()))?;
                ftc_rosnode::run::init_logging_to(level, Some(f));
            }
            None if std::env::var_os("RUST_LOG").is_some() => {
                ftc_rosnode::run::init_logging(level);
            }
            None => {}
        }
    }
    // --secure: every enclave's credentials, before anything starts.
    let keystore = match secure_keystore(a)? {
        Some(ks) => {
            check_credentials(&ks, plan, a)?;
            Some(ks)
        }
        None => None,
    };
    if let (false, Some(dir)) = (a.container, &logs) {
        // The launcher's own participant (the collector) logs as a node
        // does: what its DDS stack saw is in logs/ftc_launch.log.
        let f = std::fs::File::create(dir.join("ftc_launch.log"))
            .map_err(|e| format!("cannot create {}/ftc_launch.log: {e}", dir.display()))?;
        ftc_rosnode::run::init_logging_to(level, Some(f));
    }
    let ctx = match keystore {
        Some(ks) => {
            let vars = ftc_rosnode::security::env_for(&ks, COLLECTOR);
            ftc_rosnode::context_with(&|k| {
                vars.iter()
                    .find(|(n, _)| *n == k)
                    .map(|(_, v)| v.clone())
                    .or_else(|| std::env::var(k).ok())
            })?
        }
        None => ftc_rosnode::context()?,
    };
    if a.container {
        ftc_rosnode::bus::set_participant(ctx.domain_participant());
    }
    let launcher = Launcher::new(&ctx, sc, plan.mode)?;
    let nodes = Nodes::start(ctx, a, plan, logs).await?;
    if !a.quiet {
        eprintln!(
            "launched {} nodes ({}, {} mode{}) in domain {}",
            plan.specs.len(),
            match (a.container, a.group) {
                (true, _) => match &nodes.workers {
                    Some(w) => format!("one process, the agents on {} worker threads", w.len()),
                    None => "one process".to_string(),
                },
                (false, Grouping::Node) => "one process each".to_string(),
                (false, Grouping::Agent) =>
                    format!("{} processes: one per agent", nodes.procs.len()),
            },
            plan.mode.name(),
            if plan.realtime() {
                format!(", period {} ms", plan.period_ms)
            } else {
                String::new()
            },
            ftc_rosnode::domain_id()?
        );
    }
    Ok((launcher, nodes))
}

/// The launcher's own node `/ftc_launch` (coordinator and collector): what
/// it subscribes to and, in lockstep, its reports of complete rows.
struct Launcher {
    node: Node,
    ready: Sub<StepDone>,
    /// Realtime: the time of step 0, once the relay has fixed it.
    start: Option<Sub<Clock>>,
    closed: Sub<StepDone>,
    stats: Sub<LinkStatsArray>,
    diag: Sub<DiagnosticArray>,
    states: Vec<Sub<AgentState>>,
    outputs: Vec<Sub<AgentOutput>>,
    estimates: Vec<Sub<Estimate>>,
    triggers: Vec<Sub<TriggerStatus>>,
    flow: Option<FlowControl>,
    /// Realtime: the collector's own READY (step 0 waits for it).
    ready_pub: Option<Pub<StepDone>>,
}

impl Launcher {
    fn new(ctx: &Context, sc: &Scenario, mode: Mode) -> Result<Launcher, String> {
        let mut node = ctx
            .new_node(
                NodeName::new("/", COLLECTOR.trim_start_matches('/')).map_err(|e| e.to_string())?,
                ftc_rosnode::host::suite_node_options().enable_rosout(true),
            )
            .map_err(|e| format!("cannot create the launcher node: {e:?}"))?;
        // Every node writes READY: the reader keeps each one's history.
        let writers = topics::graph_nodes_at_most(sc.dims.agents());
        let ready = make_sub_keeping::<StepDone>(
            &mut node,
            topics::READY,
            QosClass::Step,
            QosClass::Step.reader_depth(writers),
        )?;
        // Realtime: the start time, and the collector's own READY.
        let realtime = mode == Mode::Realtime;
        let start = realtime
            .then(|| make_sub::<Clock>(&mut node, topics::START_TIME, QosClass::Clock))
            .transpose()?;
        let flow = match mode {
            Mode::Realtime => None,
            Mode::Lockstep => Some(FlowControl::new(&mut node, sc.sample_time)?),
        };
        let ready_pub = realtime
            .then(|| make_pub::<StepDone>(&mut node, topics::READY, QosClass::Step))
            .transpose()?;
        let closed = make_sub::<StepDone>(&mut node, topics::STEP_CLOSED, QosClass::Step)?;
        let stats = make_sub::<LinkStatsArray>(&mut node, topics::LINK_STATS, QosClass::Step)?;
        let diag = make_sub_keeping::<DiagnosticArray>(
            &mut node,
            topics::DIAGNOSTICS,
            QosClass::Diagnostics,
            QosClass::Diagnostics.reader_depth(writers),
        )?;
        let (mut states, mut outputs, mut estimates, mut triggers) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        // The row readers keep REALTIME_ROW_DEPTH samples in realtime (the
        // writers run on their own timers: a collector behind by more than
        // the writers' 64 samples lost the oldest from its reader's cache).
        let depth = match mode {
            Mode::Realtime => REALTIME_ROW_DEPTH,
            Mode::Lockstep => ftc_params::validate::STEP_HISTORY_DEPTH,
        };
        for i in 0..sc.dims.agents() {
            let ns = agent_namespace(i);
            let topic = |t: &str| format!("{ns}/{t}");
            let step = QosClass::Step;
            states.push(make_sub_keeping(
                &mut node,
                &topic(topics::STATE),
                step,
                depth,
            )?);
            outputs.push(make_sub_keeping(
                &mut node,
                &topic(topics::OUTPUT),
                step,
                depth,
            )?);
            estimates.push(make_sub_keeping(
                &mut node,
                &topic(topics::ESTIMATE),
                step,
                depth,
            )?);
            triggers.push(make_sub_keeping(
                &mut node,
                &topic(topics::TRIGGER),
                step,
                depth,
            )?);
        }
        let spinner = node.spinner().map_err(|e| format!("{e:?}"))?;
        tokio::spawn(async move {
            let _ = spinner.spin().await;
        });
        Ok(Launcher {
            node,
            ready,
            start,
            closed,
            stats,
            diag,
            states,
            outputs,
            estimates,
            triggers,
            flow,
            ready_pub,
        })
    }

    /// The row readers without a matched writer yet (a reader on the
    /// container's bus has its writers).
    fn unmatched(&self) -> usize {
        let n = &self.node;
        unmatched(&self.states, n)
            + unmatched(&self.outputs, n)
            + unmatched(&self.estimates, n)
            + unmatched(&self.triggers, n)
    }

    /// Realtime: READY on /ftc/ready for the relay (step 0 waits for it).
    fn say_ready(&self, counters: &mut ftc_rosnode::diag::Counters) {
        if let Some(p) = &self.ready_pub {
            let m = StepDone {
                header: ftc_msgs::std_msgs::Header::of_step(0, 0, ""),
                node: COLLECTOR.to_string(),
                step: StepDone::READY,
                sent: 0,
            };
            p.publish(&self.node, counters, m);
        }
    }
}

/// Lockstep flow control: the launcher reports on /ftc/step_done the last
/// step whose rows it has in full; the relay runs at most a window ahead.
struct FlowControl {
    publisher: Pub<StepDone>,
    counters: ftc_rosnode::diag::Counters,
    reported: u64,
    at: Instant,
    sample_ns: u64,
}

impl FlowControl {
    fn new(node: &mut Node, sample_time: f64) -> Result<FlowControl, String> {
        Ok(FlowControl {
            publisher: make_pub::<StepDone>(node, topics::STEP_DONE, QosClass::Step)?,
            counters: ftc_rosnode::diag::Counters::default(),
            reported: 0,
            at: Instant::now(),
            sample_ns: ftc_rosnode::sample_ns(sample_time),
        })
    }

    /// Reports `complete` steps every 8 steps (the relay may run 32
    /// ahead), sooner when the run is slow, and again every 200 ms (a lost
    /// report must not stall the relay).
    fn report(&mut self, node: &Node, complete: u64) {
        let since = self.at.elapsed();
        let due = complete >= self.reported + 8
            || (complete > self.reported && since > Duration::from_millis(20))
            || (complete > 0 && since > Duration::from_millis(200));
        if !due {
            return;
        }
        self.reported = complete;
        self.at = Instant::now();
        let k = complete - 1;
        let m = StepDone {
            header: ftc_msgs::std_msgs::Header::of_step(k, self.sample_ns, ""),
            node: COLLECTOR.to_string(),
            step: k,
            sent: 0,
        };
        self.publisher.publish(node, &mut self.counters, m);
    }
}

/// One node started as a child process.
struct Proc {
    spec: ProcSpec,
    child: Option<Child>,
    restarts: u32,
    exit: Option<std::process::ExitStatus>,
}

/// A node of the container: a task on the launcher's thread, or on one
/// of the worker threads (`--threads`).
enum Task {
    Local(tokio::task::JoinHandle<Result<(), String>>),
    Worker(crate::workers::WorkerTask),
}

impl Task {
    fn is_finished(&mut self) -> bool {
        match self {
            Task::Local(h) => h.is_finished(),
            Task::Worker(w) => w.is_finished(),
        }
    }

    /// How it ended, once it has (given once).
    fn take_end(&mut self) -> Option<crate::workers::TaskEnd> {
        match self {
            Task::Local(h) => {
                futures::FutureExt::now_or_never(&mut *h).map(|r| r.map_err(|e| e.to_string()))
            }
            Task::Worker(w) => w.take_end(),
        }
    }

    /// Waits at most `d` for it to end.
    async fn wait(&mut self, d: Duration) {
        match self {
            // A finished task may have given its output to check_tasks
            // already: polling it again would panic.
            Task::Local(h) if !h.is_finished() => {
                let _ = tokio::time::timeout(d, h).await;
            }
            Task::Local(_) => {}
            Task::Worker(w) => {
                let _ = tokio::time::timeout(d, w.wait()).await;
            }
        }
    }
}

/// The nodes this launcher runs: child processes, or the container's
/// tasks on the launcher's participant.
struct Nodes {
    procs: Vec<Proc>,
    tasks: Vec<(NodeSpec, Task)>,
    ctx: Context,
    stop_tx: watch::Sender<bool>,
    stop_rx: watch::Receiver<bool>,
    bins: PathBuf,
    logs: Option<PathBuf>,
    realtime: bool,
    /// --secure: the keystore (absolute).
    keystore: Option<PathBuf>,
    /// --container --threads N (N > 0): the agents' worker threads.
    workers: Option<crate::workers::Workers>,
}

/// Starts `s` as a task of the container: an agent's node on the worker
/// of its agent, if there are workers; any other node on this thread.
fn start_task(
    s: &NodeSpec,
    ctx: &Context,
    stop: &watch::Receiver<bool>,
    workers: Option<&crate::workers::Workers>,
) -> Result<Task, String> {
    if let (Some(w), Some(agent)) = (workers, s.agent) {
        return w
            .start_node(agent, s.role, &s.fqn, s.args.clone(), ctx, stop)
            .map(Task::Worker);
    }
    let setup =
        NodeSetup::from_args(s.role, s.args.clone()).map_err(|e| format!("{}: {e}", s.fqn))?;
    let fut = node_fn(s.role)(ctx.clone(), setup, stop.clone());
    Ok(Task::Local(tokio::task::spawn_local(
        ftc_rosnode::run::flushed(fut, ftc_rosnode::run::FLUSH_WAIT),
    )))
}

impl Nodes {
    /// Starts every node of the plan but the `--external` ones (processes
    /// `--stagger-ms` apart).
    async fn start(
        ctx: Context,
        a: &LaunchArgs,
        plan: &Plan,
        logs: Option<PathBuf>,
    ) -> Result<Nodes, String> {
        let (stop_tx, stop_rx) = watch::channel(false);
        let mut nodes = Nodes {
            procs: Vec::new(),
            tasks: Vec::new(),
            ctx,
            stop_tx,
            stop_rx,
            bins: bin_dir()?,
            logs,
            realtime: plan.realtime(),
            keystore: secure_keystore(a)?,
            workers: None,
        };
        if a.container {
            if let Some(n) = a.threads.filter(|&n| n > 0) {
                nodes.workers = Some(crate::workers::Workers::start(n)?);
            }
            for s in plan.specs.iter().filter(|s| !a.external.contains(&s.fqn)) {
                let task = start_task(s, &nodes.ctx, &nodes.stop_rx, nodes.workers.as_ref())?;
                nodes.tasks.push((s.clone(), task));
            }
            return Ok(nodes);
        }
        for p in processes(&plan.specs, a.group, &a.external) {
            if a.stagger_ms > 0 && !nodes.procs.is_empty() {
                tokio::time::sleep(Duration::from_millis(a.stagger_ms)).await;
            }
            let child = spawn(
                &p,
                &nodes.bins,
                nodes.logs.as_deref(),
                nodes.realtime,
                nodes.keystore.as_deref(),
            )?;
            nodes.procs.push(Proc {
                spec: p,
                child: Some(child),
                restarts: 0,
                exit: None,
            });
        }
        Ok(nodes)
    }

    fn restarts(&self) -> u32 {
        self.procs.iter().map(|p| p.restarts).sum()
    }

    /// A child process that has exited: with `--respawn`, before the last
    /// step, restarted where it stopped (its resume arguments from what the
    /// collector has); otherwise a failure if it failed. Returns the last
    /// failure.
    fn check_procs(
        &mut self,
        a: &LaunchArgs,
        collector: &Collector,
        closed: Option<u64>,
        start_ns: Option<u64>,
        finished_steps: bool,
    ) -> Option<String> {
        let mut failure = None;
        for p in &mut self.procs {
            let Some(c) = p.child.as_mut() else {
                continue;
            };
            let Ok(Some(status)) = c.try_wait() else {
                continue;
            };
            p.child = None;
            p.exit = Some(status);
            let early = !finished_steps || !status.success();
            if early && a.respawn && !finished_steps {
                p.restarts += 1;
                let fqns = p.spec.fqns().join(", ");
                if !a.quiet {
                    eprintln!(
                        "{fqns} exited ({status}); restarting it (restart {})",
                        p.restarts
                    );
                }
                // Continue exactly where the dead process stopped: every
                // node of it (an agent's three with --group agent).
                let mut again = p.spec.clone();
                let who: Vec<_> = again.nodes.iter().map(|n| (n.role, n.agent)).collect();
                let resumes = collector.process_resume_args(&who, closed);
                for (n, resume) in again.nodes.iter_mut().zip(resumes) {
                    if !a.quiet && !resume.is_empty() {
                        eprintln!(
                            "{} resumes after step {}",
                            n.fqn,
                            resume[1].split(":=").nth(1).unwrap_or("?")
                        );
                    }
                    n.args.extend(resume);
                    // Realtime: the time of step 0 the graph runs on (the
                    // relay that published it may be the one that died).
                    if let (true, Some(t)) = (self.realtime, start_ns) {
                        if !n.args.iter().any(|x| x.starts_with("start_time_ns:=")) {
                            n.args
                                .extend(["-p".to_string(), format!("start_time_ns:={t}")]);
                        }
                    }
                }
                match spawn(
                    &again,
                    &self.bins,
                    self.logs.as_deref(),
                    self.realtime,
                    self.keystore.as_deref(),
                ) {
                    Ok(c) => {
                        p.child = Some(c);
                        p.exit = None;
                    }
                    Err(e) => failure = Some(e),
                }
            } else if early && !status.success() {
                let msg = format!("{} failed ({status})", p.spec.fqns().join(", "));
                if p.spec.nodes.iter().all(|n| n.role.only_watches()) {
                    // The live view only watches: the run goes on.
                    eprintln!("warning: {msg}; the run goes on without the live view");
                } else {
                    failure = Some(msg);
                }
            }
        }
        failure
    }

    /// A container task that has ended before the last step: restarted
    /// (`--respawn`, afresh) or the run's failure.
    fn check_tasks(
        &mut self,
        a: &LaunchArgs,
        finished_steps: bool,
    ) -> Result<Option<String>, String> {
        let mut failure = None;
        let mut watcher_gone = None;
        for (idx, (spec, h)) in self.tasks.iter_mut().enumerate() {
            if finished_steps || !h.is_finished() {
                continue;
            }
            let msg = match h.take_end() {
                Some(Ok(Ok(()))) => format!("{} stopped early", spec.fqn),
                Some(Ok(Err(e))) => format!("{} failed: {e}", spec.fqn),
                Some(Err(e)) => format!("{} panicked: {e}", spec.fqn),
                None => continue,
            };
            if spec.role.only_watches() && !a.respawn {
                // The live view only watches: the run goes on (its task,
                // finished, is not polled again).
                eprintln!("warning: {msg}; the run goes on without the live view");
                watcher_gone = Some(idx);
            } else if a.respawn {
                if !a.quiet {
                    eprintln!("{msg}; restarting it");
                }
                *h = start_task(spec, &self.ctx, &self.stop_rx, self.workers.as_ref())?;
            } else {
                failure = Some(msg);
            }
        }
        if let Some(idx) = watcher_gone {
            self.tasks.remove(idx);
        }
        Ok(failure)
    }

    /// Asks the nodes to stop, waits, then kills what is left. The
    /// recorder and the live view go last, once every publisher has
    /// flushed and left.
    async fn shutdown(&mut self) {
        let _ = self.stop_tx.send(true);
        for last in [false, true] {
            let batch = |p: &Proc| (p.spec.has(Role::Recorder) || p.spec.has(Role::Live)) == last;
            for p in self.procs.iter().filter(|p| batch(p)) {
                if let Some(c) = &p.child {
                    signal(c, SIGINT);
                }
            }
            let deadline = Instant::now() + Duration::from_secs(if last { 10 } else { 5 });
            for p in self.procs.iter_mut().filter(|p| batch(p)) {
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
        for (_, mut h) in std::mem::take(&mut self.tasks) {
            h.wait(Duration::from_secs(5)).await;
        }
    }
}

// ---------------------------------------------------------------------------
// Run

/// The run as the launcher follows it: who is up, which step /clock
/// shows, what has been collected, what went wrong.
struct Run<'a> {
    a: &'a LaunchArgs,
    plan: &'a Plan,
    steps: u64,
    t_start: Instant,
    ready: BTreeSet<String>,
    /// Lockstep: the relay closes step k once every observer and controller
    /// is done with it (which implies the agents are).
    closed: Option<u64>,
    collector: Collector,
    /// The step /clock shows.
    k: Option<u64>,
    finished_steps: bool,
    failure: Option<String>,
    interrupted: bool,
    last_progress: Instant,
    discovery_deadline: Instant,
    /// Realtime: the wait for the last rows after the last step has begun.
    final_wait: bool,
    /// Realtime: the wall-clock time of step 0 (given, or as the relay
    /// fixed it on /ftc/start_time).
    start_ns: Option<u64>,
    /// When step 0 started (realtime: the instant of `start_ns`).
    started: Option<Instant>,
    bar: Option<indicatif::ProgressBar>,
    /// Divergence (the rule of `ftc sim`, on the collected rows).
    watch: Watch,
    network_radius: f64,
    /// When the last expected READY arrived, counted from the launch's start.
    all_ready: Option<Duration>,
    /// The processes' CPU time and memory at step 0, at step
    /// [`RSS_SETTLED_STEP`] and after the last step.
    usage: Usage,
    /// Realtime: the collector's READY (when it last said it, when first),
    /// and how many of its row readers had no writer yet when it had seen
    /// every node READY.
    said_ready: Option<Instant>,
    collector_ready_at: Option<Duration>,
    unmatched_at_all_ready: Option<usize>,
    unmatched_now: Option<usize>,
    ready_counters: ftc_rosnode::diag::Counters,
}

/// The step at which launch.json samples every process's memory a second
/// time: the suite's histories (keep last 1024 on the relay's deliveries)
/// are full by then, so the memory after it should not grow with the steps.
const RSS_SETTLED_STEP: u64 = 1000;

/// [`ProcUsage`] samples of a run.
#[derive(Debug, Default)]
struct Usage {
    step0: Option<Sample>,
    settled: Option<Sample>,
    end: Option<Sample>,
}

/// Every process's usage at one instant.
#[derive(Debug)]
struct Sample {
    procs: Vec<ProcUsage>,
    /// When, on the wall clock (ns since the Unix epoch).
    wall_ns: u64,
}

/// One process's CPU time and memory, from /proc/<pid>/stat and status.
#[derive(Debug, Clone)]
struct ProcUsage {
    name: String,
    pid: u32,
    /// utime + stime, seconds.
    cpu_s: f64,
    /// VmRSS and VmHWM (the peak since the process started), kB.
    rss_kb: u64,
    hwm_kb: u64,
}

extern "C" {
    fn sysconf(name: i32) -> i64;
}

/// `_SC_CLK_TCK` on Linux.
const SC_CLK_TCK: i32 = 2;

impl ProcUsage {
    /// The process `pid` now (`None` if /proc cannot tell: not Linux, or
    /// the process is gone).
    fn of(name: &str, pid: u32) -> Option<ProcUsage> {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
        // The fields after the command name (which may hold spaces):
        // state is field 3, utime 14, stime 15.
        let rest = &stat[stat.rfind(')')? + 1..];
        let f: Vec<&str> = rest.split_whitespace().collect();
        let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
        // SAFETY: sysconf only reads a system constant.
        let hz = unsafe { sysconf(SC_CLK_TCK) }.max(1) as f64;
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
        let kb = |key: &str| {
            status
                .lines()
                .find(|l| l.starts_with(key))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse::<u64>().ok())
                .unwrap_or(0)
        };
        Some(ProcUsage {
            name: name.to_string(),
            pid,
            cpu_s: ticks as f64 / hz,
            rss_kb: kb("VmRSS:"),
            hwm_kb: kb("VmHWM:"),
        })
    }

    /// The launcher (in a container: with every node) and every node process.
    fn sample(nodes: &Nodes) -> Sample {
        let me = ProcUsage::of("launcher", std::process::id());
        let procs = nodes.procs.iter().filter_map(|p| {
            let pid = p.child.as_ref().and_then(|c| c.id())?;
            ProcUsage::of(&p.spec.name, pid)
        });
        Sample {
            procs: me.into_iter().chain(procs).collect(),
            wall_ns: ftc_rosnode::time::wall_ns(),
        }
    }
}

/// The `Instant` of a wall-clock time (ns since the Unix epoch).
fn instant_of_wall(t: u64) -> Instant {
    let now = ftc_rosnode::time::wall_ns();
    let i = Instant::now();
    if t >= now {
        i + Duration::from_nanos(t - now)
    } else {
        i.checked_sub(Duration::from_nanos(now - t)).unwrap_or(i)
    }
}

/// The messages of one topic per agent, as one stream of (agent, message).
fn per_agent<M: RosMsg>(
    subs: &[Sub<M>],
) -> impl futures::Stream<Item = (usize, Result<(M, ()), String>)> + '_ {
    select_all(
        subs.iter()
            .enumerate()
            .map(|(i, s)| s.stream().map(move |r| (i, r)).boxed_local()),
    )
}

impl<'a> Run<'a> {
    fn new(
        a: &'a LaunchArgs,
        plan: &'a Plan,
        sc: &Scenario,
        t_start: Instant,
        csv: Csv,
    ) -> Run<'a> {
        Run {
            a,
            plan,
            steps: sc.steps,
            t_start,
            ready: BTreeSet::new(),
            closed: None,
            collector: {
                let mut c = Collector::new(sc, csv, collector_ahead(plan.mode));
                if let (true, Some(t0)) = (plan.realtime(), plan.start_ns) {
                    c.set_clock(t0, (plan.period_ms * 1e6) as u64);
                }
                c
            },
            k: None,
            finished_steps: false,
            failure: None,
            interrupted: false,
            last_progress: Instant::now(),
            discovery_deadline: Instant::now() + Duration::from_secs_f64(a.discovery_timeout),
            final_wait: false,
            start_ns: plan.start_ns,
            started: None,
            bar: (!a.quiet).then(|| crate::progress_bar(sc.steps, "steps")),
            watch: Watch::new(sc),
            network_radius: sc.radii.network,
            all_ready: None,
            usage: Usage::default(),
            said_ready: None,
            collector_ready_at: None,
            unmatched_at_all_ready: None,
            unmatched_now: None,
            ready_counters: Default::default(),
        }
    }

    /// Until every row and final report is in, a failure, or a signal.
    async fn run(&mut self, mut launcher: Launcher, nodes: &mut Nodes) -> Result<(), String> {
        let mut flow = launcher.flow.take();
        let node = &launcher.node;
        let ready = launcher.ready.stream();
        let start = match &launcher.start {
            Some(s) => s.stream().left_stream(),
            None => futures::stream::pending().right_stream(),
        };
        let closed = launcher.closed.stream();
        let stats = launcher.stats.stream();
        let diag = launcher.diag.stream();
        let states = per_agent(&launcher.states);
        let outputs = per_agent(&launcher.outputs);
        let ests = per_agent(&launcher.estimates);
        let trigs = per_agent(&launcher.triggers);
        futures::pin_mut!(ready, start, closed, stats, diag, states, outputs, ests, trigs);
        let mut tick = tokio::time::interval(Duration::from_millis(50));
        let ctrl_c = ftc_rosnode::run::wait_for_signal();
        futures::pin_mut!(ctrl_c);
        loop {
            self.collector_ready(&launcher);
            self.advance();
            self.sample_usage(nodes);
            if let Some(f) = &mut flow {
                f.report(node, self.collector.complete_steps());
            }
            self.watch_divergence();
            if self.done() || self.failure.is_some() || self.interrupted {
                self.sample_end(nodes);
                return Ok(());
            }
            tokio::select! {
                Some(r) = ready.next() => if let Ok((d, _)) = r { self.on_ready(d) },
                Some(r) = start.next() => if let Ok((c, _)) = r { self.on_start(c) },
                Some(r) = closed.next() => if let Ok((d, _)) = r { self.on_closed(d) },
                Some((i, r)) = states.next() => if let Ok((m, _)) = r { self.collector.state(i, m) },
                Some((i, r)) = outputs.next() => if let Ok((m, _)) = r { self.collector.output(i, m) },
                Some((i, r)) = ests.next() => if let Ok((m, _)) = r { self.collector.estimate(i, m) },
                Some((i, r)) = trigs.next() => if let Ok((m, _)) = r { self.collector.trigger(i, m) },
                Some(r) = stats.next() => if let Ok((m, _)) = r { self.on_link_stats(m) },
                Some(r) = diag.next() => if let Ok((m, _)) = r { self.on_diagnostics(m) },
                _ = tick.tick() => self.on_tick(nodes)?,
                _ = &mut ctrl_c => self.interrupted = true,
            }
        }
    }

    /// Realtime, before step 0 is fixed: once every node is READY and each
    /// row reader has matched its writer, the collector says READY (every
    /// 200 ms until the relay fixes step 0).
    fn collector_ready(&mut self, launcher: &Launcher) {
        if !self.plan.collector_ready
            || self.start_ns.is_some()
            || !self.ready.is_superset(&self.plan.expected)
            || self
                .said_ready
                .is_some_and(|t| t.elapsed() < Duration::from_millis(200))
        {
            return;
        }
        let unmatched = launcher.unmatched();
        self.unmatched_at_all_ready.get_or_insert(unmatched);
        self.unmatched_now = Some(unmatched);
        if unmatched > 0 {
            return;
        }
        launcher.say_ready(&mut self.ready_counters);
        self.said_ready = Some(Instant::now());
        if self.collector_ready_at.is_none() {
            self.collector_ready_at = Some(self.t_start.elapsed());
        }
    }

    /// Whether step 0 is fixed: lockstep and an outside /clock always
    /// (the steps follow the graph, or that clock); realtime once the
    /// relay has published the time of step 0.
    fn start_known(&self) -> bool {
        !self.plan.realtime() || self.a.use_sim_time || self.start_ns.is_some()
    }

    /// Advances the run as far as it can go: step 0 once every node is up
    /// (realtime: and the relay has fixed its time), then as the relay
    /// closes steps (lockstep), as every row is in (an external /clock), or
    /// with the wall clock (realtime).
    fn advance(&mut self) {
        if self.k.is_none() && self.ready.is_superset(&self.plan.expected) && self.start_known() {
            if !self.a.quiet {
                eprintln!(
                    "all {} nodes up after {:.1} s",
                    self.plan.expected.len(),
                    self.t_start.elapsed().as_secs_f64()
                );
            }
            // Realtime: the run's time counts from step 0 on the wall clock.
            self.started = Some(match (self.plan.realtime(), self.start_ns) {
                (true, Some(t0)) => instant_of_wall(t0),
                _ => Instant::now(),
            });
            self.k = Some(0);
            self.last_progress = Instant::now();
        }
        let Some(cur) = self.k else {
            return;
        };
        let realtime = self.plan.realtime();
        if !realtime && !self.finished_steps && self.closed.is_some_and(|c| c >= cur) {
            let c = self.closed.unwrap_or(cur);
            self.last_progress = Instant::now();
            if c + 1 < self.steps {
                self.k = Some(c + 1);
            } else {
                self.finished_steps = true;
            }
        }
        if self.a.use_sim_time && !self.finished_steps {
            // Someone else's /clock drives the run: done when every row is in.
            if self.collector.missing() == 0 {
                self.finished_steps = true;
                self.last_progress = Instant::now();
            }
        } else if realtime && !self.finished_steps {
            let now_step = self.start_ns.and_then(|t0| {
                let now = ftc_rosnode::time::wall_ns();
                (now >= t0).then(|| (now - t0) / (self.plan.period_ms * 1e6) as u64)
            });
            if let Some(s) = now_step {
                self.k = Some(s.max(cur));
                if s >= self.steps {
                    self.finished_steps = true;
                    self.last_progress = Instant::now();
                }
            }
        }
    }

    /// Prints what the divergence watch sees in the newly complete steps.
    fn watch_divergence(&mut self) {
        for e in self.collector.watch(&mut self.watch) {
            let error = matches!(e, Event::Diverged { .. });
            if !self.a.quiet || error {
                if let Some(b) = &self.bar {
                    b.suspend(|| eprintln!("{}", e.message(self.network_radius)));
                } else {
                    eprintln!("{}", e.message(self.network_radius));
                }
            }
        }
    }

    /// Every step run, every row in, the relay's last statistics and every
    /// started node's last step on /diagnostics; or the loop diverged.
    fn done(&self) -> bool {
        if self.collector.diverged().is_some() {
            return true;
        }
        let last = self.steps.saturating_sub(1);
        let c = &self.collector;
        let stats_ok = c.links.as_ref().is_some_and(|l| l.step >= last);
        let diags_ok = self.plan.reporters.iter().all(|n| {
            c.diagnostics.get(n).is_some_and(|st| {
                st.values.iter().any(|kv| {
                    kv.key == "last_step" && kv.value.parse::<u64>().is_ok_and(|v| v >= last)
                })
            })
        });
        self.finished_steps && c.missing() == 0 && stats_ok && diags_ok
    }

    /// The relay has fixed step 0 (a copy of the same time changes nothing).
    fn on_start(&mut self, c: Clock) {
        let t = c.clock.as_nanos();
        if self.start_ns.is_none() && t > 0 {
            self.start_ns = Some(t);
            self.collector
                .set_clock(t, (self.plan.period_ms * 1e6) as u64);
        }
    }

    fn on_ready(&mut self, d: StepDone) {
        // Not this collector's own READY (for the relay).
        if d.step == StepDone::READY && d.node != COLLECTOR {
            self.ready.insert(d.node);
            if self.all_ready.is_none() && self.ready.is_superset(&self.plan.expected) {
                self.all_ready = Some(self.t_start.elapsed());
            }
        }
    }

    /// The processes' usage once at step 0 and once at step
    /// [`RSS_SETTLED_STEP`] ([`Run::sample_end`]: after the last step).
    fn sample_usage(&mut self, nodes: &Nodes) {
        let u = &mut self.usage;
        if self.k.is_some() && u.step0.is_none() {
            u.step0 = Some(ProcUsage::sample(nodes));
        }
        if self.k.is_some_and(|k| k >= RSS_SETTLED_STEP) && u.settled.is_none() {
            u.settled = Some(ProcUsage::sample(nodes));
        }
    }

    /// The processes' usage when the run ends, if its steps have been
    /// scheduled to the last: the same instant as `run_seconds`' end. Not
    /// at the last step's scheduled time (realtime), when a graph that
    /// falls behind still has steps to run: its CPU per step would count
    /// only what it did until then, at most the cores times the period.
    fn sample_end(&mut self, nodes: &Nodes) {
        if self.finished_steps && self.usage.end.is_none() {
            self.usage.end = Some(ProcUsage::sample(nodes));
        }
    }

    /// Only the relay closes steps, and only steps of the run.
    fn on_closed(&mut self, d: StepDone) {
        if d.node == topics::NETSIM && d.step < self.steps {
            self.closed = Some(self.closed.map_or(d.step, |c| c.max(d.step)));
        } else {
            self.collector.reject();
        }
    }

    fn on_link_stats(&mut self, m: LinkStatsArray) {
        if self
            .collector
            .links
            .as_ref()
            .is_none_or(|l| m.step >= l.step)
        {
            self.collector.links = Some(m);
        }
    }

    fn on_diagnostics(&mut self, m: DiagnosticArray) {
        for st in m.status {
            self.collector.diagnostics.insert(st.name.clone(), st);
        }
    }

    /// Every 50 ms: progress, the status file, dead nodes, timeouts.
    fn on_tick(&mut self, nodes: &mut Nodes) -> Result<(), String> {
        if let (Some(b), Some(cur)) = (&self.bar, self.k) {
            b.set_position(cur.min(self.steps));
        }
        if let Some(f) = &self.a.status_file {
            self.write_status(f, nodes);
        }
        let closed = self.closed;
        let start = self.start_ns;
        if let Some(f) =
            nodes.check_procs(self.a, &self.collector, closed, start, self.finished_steps)
        {
            self.failure = Some(f);
        }
        if let Some(f) = nodes.check_tasks(self.a, self.finished_steps)? {
            self.failure = Some(f);
        }
        if self.k.is_none() && Instant::now() > self.discovery_deadline {
            self.failure = Some(self.not_up(nodes));
        }
        self.check_timeouts();
        Ok(())
    }

    /// The run's progress as a small JSON file (written whole, then renamed).
    fn write_status(&self, f: &Path, nodes: &Nodes) {
        let pids: BTreeMap<String, u32> = nodes
            .procs
            .iter()
            .filter_map(|p| Some((p, p.child.as_ref().and_then(|c| c.id())?)))
            .flat_map(|(p, id)| p.spec.nodes.iter().map(move |n| (n.fqn.clone(), id)))
            .collect();
        let st = serde_json::json!({
            "ready": self.ready.len(),
            "nodes": self.plan.expected.len(),
            "step": self.k,
            "closed": self.closed,
            "rows_missing": self.collector.missing(),
            "restarts": nodes.restarts(),
            "pids": pids,
        });
        let tmp = f.with_extension("tmp");
        if std::fs::write(&tmp, st.to_string()).is_ok() {
            let _ = std::fs::rename(&tmp, f);
        }
    }

    /// The error of a discovery timeout, with the last lines of the log of
    /// every node not up (so the cause is in the error).
    fn not_up(&self, nodes: &Nodes) -> String {
        let missing: Vec<&String> = self.plan.expected.difference(&self.ready).collect();
        let mut msg = if missing.is_empty() {
            let why = match self.unmatched_now {
                Some(n) if n > 0 => format!(
                    " (the collector waits: {n} of its row readers have not matched their writer)"
                ),
                _ => String::new(),
            };
            format!(
                "every node is up, but the relay has not fixed step 0 on {} after {} s{why}",
                topics::START_TIME,
                self.a.discovery_timeout
            )
        } else {
            format!(
                "nodes not up after {} s: {missing:?}",
                self.a.discovery_timeout
            )
        };
        // The graph never started: say whether anything stepped anyway.
        let stepped = self.collector.any_row()
            || self.collector.diagnostics.values().any(|st| {
                st.values
                    .iter()
                    .any(|kv| kv.key == "last_step" && kv.value.parse::<u64>().is_ok())
            });
        msg.push_str(if stepped {
            "; some nodes had run steps"
        } else {
            "; stopped before step 0 (no node has run a step)"
        });
        let Some(dir) = nodes.logs.as_deref() else {
            return msg;
        };
        // Every node up but no step 0: the relay's log says whom it waits for.
        let relay = topics::NETSIM.to_string();
        let tails = if missing.is_empty() {
            vec![&relay]
        } else {
            missing
        };
        for fqn in &tails {
            // The log of the process the node runs in.
            let name = nodes
                .procs
                .iter()
                .find(|p| p.spec.nodes.iter().any(|n| &&n.fqn == fqn))
                .map_or_else(|| log_name(fqn), |p| p.spec.name.clone());
            if let Ok(text) = std::fs::read_to_string(dir.join(format!("{name}.log"))) {
                let lines: Vec<&str> = text
                    .lines()
                    .filter(|l| !l.contains("Inconsistent topic update"))
                    .collect();
                let tail = lines[lines.len().saturating_sub(8)..].join("\n  ");
                msg.push_str(&format!("\n{fqn} log (last lines):\n  {tail}"));
            }
        }
        msg
    }

    /// A lockstep step that takes too long; rows still missing well after
    /// the last step; realtime: the wait for the last rows begins.
    fn check_timeouts(&mut self) {
        let realtime = self.plan.realtime();
        let step_timeout = Duration::from_secs_f64(self.a.step_timeout);
        if !realtime
            && self.k.is_some()
            && !self.finished_steps
            && self.last_progress.elapsed() > step_timeout
        {
            let cur = self.k.unwrap_or(0);
            let late: Vec<String> = self.collector.late_nodes(cur);
            self.failure = Some(format!(
                "step {cur} not finished after {} s (no row yet from: {late:?})",
                self.a.step_timeout
            ));
        }
        let grace = Duration::from_secs(if realtime { 5 } else { 0 });
        if self.finished_steps && self.last_progress.elapsed() > step_timeout + grace {
            let what = self
                .collector
                .first_missing()
                .map(|(s, i, w)| format!("{w} of {} at step {s}", ftc_params::agent_name(i)))
                .unwrap_or_else(|| "final statistics".into());
            self.failure = Some(format!(
                "run finished but {} rows are missing (first: {what}; {})",
                self.collector.missing(),
                self.collector.intake_note()
            ));
        }
        if realtime && self.finished_steps && !self.final_wait {
            self.final_wait = true;
            self.last_progress = Instant::now();
        }
    }
}

// ---------------------------------------------------------------------------
// Outputs

/// Writes trajectory.csv, summary.json and launch.json (with --out),
/// prints the summary, draws the figures (with --plot).
fn outputs(
    a: &LaunchArgs,
    sc: &Scenario,
    plan: &Plan,
    run: &mut Run,
    run_time: Duration,
    nodes: &Nodes,
) -> Result<ExitCode, String> {
    let summary = run.collector.finish(sc)?;
    let (collector, start_ns) = (&run.collector, run.start_ns);
    let restarts: BTreeMap<&String, u32> = nodes
        .procs
        .iter()
        .filter(|p| p.restarts > 0)
        .flat_map(|p| p.spec.nodes.iter().map(|n| (&n.fqn, p.restarts)))
        .collect();
    let group = match (a.container, a.group) {
        (true, _) => "container",
        (false, Grouping::Node) => "node",
        (false, Grouping::Agent) => "agent",
    };
    let mut launch = launch_json(
        plan,
        (group, nodes.procs.len()),
        start_ns,
        sc.steps,
        collector,
        run_time,
        &restarts,
    );
    launch["ready_seconds"] = run.all_ready.map(|d| d.as_secs_f64()).into();
    launch["collector_ready_seconds"] = run.collector_ready_at.map(|d| d.as_secs_f64()).into();
    launch["collector_unmatched_at_all_ready"] = run.unmatched_at_all_ready.into();
    launch["resources"] = resources_json(&run.usage, sc.steps);
    // The container's worker threads (`--threads`; 0: none).
    launch["threads"] = nodes.workers.as_ref().map_or(0, |w| w.len()).into();
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        std::fs::rename(dir.join(TRAJECTORY_PARTIAL), dir.join("trajectory.csv"))
            .map_err(|e| format!("trajectory.csv: {e}"))?;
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
            plan.mode.name(),
            sc.steps,
            run_time.as_secs_f64(),
            launch["steps_per_second"].as_f64().unwrap_or(0.0),
            launch["deadline_misses"],
            launch["rejected_messages"]
        );
        if a.container && nodes.workers.is_none() && launch["deadline_misses"].as_u64() > Some(0) {
            eprintln!(
                "note: every node of this container ran on one thread; `--threads N` runs the agents' nodes on N threads"
            );
        }
        if let Some(d) = &a.out {
            println!(
                "wrote {}/trajectory.csv, summary.json, launch.json, logs/",
                d.display()
            );
            if records(a) {
                println!("bag: {}/bag (ros2 bag info, Foxglove)", d.display());
            }
        }
        if let Some(addr) = &a.live {
            println!("live view was on ws://{addr} (Foxglove layout: docs/foxglove/ftc.json)");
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
    if summary.diverged {
        return Ok(ExitCode::from(crate::DIVERGED));
    }
    Ok(ExitCode::SUCCESS)
}

/// launch.json's `resources`: CPU time (user + system) of the launcher and
/// every node process from step 0 until the run is done (every step run,
/// every row in: the end of `run_seconds`), when the two samples were
/// taken (`from_ns`, `to_ns`: the wall clock) and the time between them
/// (`seconds`), and each process's resident memory at step 0, after the
/// last step, and at its peak.
fn resources_json(usage: &Usage, steps: u64) -> serde_json::Value {
    let (Some(start), Some(end)) = (&usage.step0, &usage.end) else {
        return serde_json::Value::Null;
    };
    let (from_ns, to_ns) = (start.wall_ns, end.wall_ns);
    let (start, end) = (&start.procs, &end.procs);
    let procs: Vec<serde_json::Value> = end
        .iter()
        .map(|e| {
            let s = start.iter().find(|s| s.pid == e.pid);
            let settled = usage
                .settled
                .as_ref()
                .and_then(|s| s.procs.iter().find(|s| s.pid == e.pid));
            serde_json::json!({
                "name": e.name,
                "pid": e.pid,
                "cpu_seconds": s.map(|s| e.cpu_s - s.cpu_s),
                "rss_kb_step0": s.map(|s| s.rss_kb),
                "rss_kb_step1000": settled.map(|s| s.rss_kb),
                "rss_kb_end": e.rss_kb,
                "hwm_kb": e.hwm_kb,
            })
        })
        .collect();
    // Only processes seen at both samples (a respawned one is not).
    let cpu: f64 = end
        .iter()
        .filter_map(|e| Some(e.cpu_s - start.iter().find(|s| s.pid == e.pid)?.cpu_s))
        .sum();
    serde_json::json!({
        "seconds": to_ns.saturating_sub(from_ns) as f64 * 1e-9,
        "from_ns": from_ns,
        "to_ns": to_ns,
        "cpu_seconds": cpu,
        "cpu_ms_per_step": if steps > 0 { 1e3 * cpu / steps as f64 } else { 0.0 },
        "max_hwm_kb": end.iter().map(|e| e.hwm_kb).max(),
        "processes": procs,
    })
}

/// launch.json: mode, rate, deadline misses, rejected messages, restarts,
/// every node's counters.
fn launch_json(
    plan: &Plan,
    (group, processes): (&str, usize),
    start_ns: Option<u64>,
    steps: u64,
    collector: &Collector,
    run_time: Duration,
    restarts: &BTreeMap<&String, u32>,
) -> serde_json::Value {
    // Counters as numbers (`"arrivals_accepted": 95`); a value that is not
    // one (`last_step` before the first step: "-") stays text.
    let counters: BTreeMap<&String, BTreeMap<&String, serde_json::Value>> = collector
        .diagnostics
        .iter()
        .map(|(name, st)| {
            let values = st.values.iter().map(|kv| {
                let v = kv.value.parse::<u64>().map_or_else(
                    |_| serde_json::Value::from(kv.value.clone()),
                    serde_json::Value::from,
                );
                (&kv.key, v)
            });
            (name, values.collect())
        })
        .collect();
    let total = |key: &str| -> u64 {
        collector
            .diagnostics
            .values()
            .map(|st| ftc_rosnode::diag::value_of(st, key).unwrap_or(0))
            .sum()
    };
    let secs = run_time.as_secs_f64();
    let intake: serde_json::Map<String, serde_json::Value> =
        ["state", "output", "estimate", "trigger"]
            .iter()
            .zip(&collector.intake)
            .map(|(t, i)| (t.to_string(), i.json()))
            .collect();
    serde_json::json!({
        "mode": plan.mode.name(),
        "container": group == "container",
        "group": group,
        "processes": processes,
        "period_ms": plan.period_ms,
        "start_time_ns": start_ns,
        "nodes": plan.specs.len(),
        "steps": steps,
        "run_seconds": secs,
        "steps_per_second": if secs > 0.0 { steps as f64 / secs } else { 0.0 },
        "deadline_misses": total("deadline_misses"),
        "rejected_messages": total("rejected"),
        "collector_rejected": collector.rejected(),
        "collector_outside_window": collector.outside(),
        "collector_window_steps": collector.window_steps(),
        "collector_intake": intake,
        "restarts": restarts,
        "node_counters": counters,
    })
}

/// How many of `subs` have a DDS reader with no writer matched yet.
fn unmatched<M: ftc_msgs::RosMsg>(subs: &[ftc_rosnode::bus::Sub<M>], node: &Node) -> usize {
    subs.iter()
        .filter(|s| s.publisher_count(node) == Some(0))
        .count()
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        a: LaunchArgs,
    }

    /// The plan of `ftc launch params/paper.yaml ARGS`.
    fn try_plan(args: &[&str], bag: Option<&Path>) -> Result<Plan, String> {
        let repo = Path::new(env!("CARGO_MANIFEST_DIR"))
            .parent()
            .expect("repo");
        let file = repo.join("params/paper.yaml");
        let words = ["ftc", file.to_str().expect("path")]
            .into_iter()
            .chain(args.iter().copied());
        let a = Cli::try_parse_from(words).map_err(|e| e.to_string())?.a;
        let sc = a.scenario.load().map_err(|e| e.to_string())?;
        plan(&a, &sc, &file, bag)
    }

    fn relay(p: &Plan) -> &NodeSpec {
        p.specs
            .iter()
            .find(|s| s.role == Role::Netsim)
            .expect("relay")
    }

    fn has(s: &NodeSpec, arg: &str) -> bool {
        s.args.iter().any(|x| x == arg)
    }

    #[test]
    fn lockstep_relay_waits_for_the_collector_except_in_a_dry_run() {
        let p = try_plan(&[], None).unwrap();
        assert_eq!(p.mode, Mode::Lockstep);
        assert!(has(relay(&p), "collector:=/ftc_launch"));
        assert_eq!(p.start_ns, None);
        let d = try_plan(&["--dry-run"], None).unwrap();
        assert!(!has(relay(&d), "collector:=/ftc_launch"));
    }

    /// Realtime: the relay's step 0 waits for the collector's READY too,
    /// but not in a dry run (no collector), with a start time given by hand
    /// (no READY awaited) or in lockstep (flow control instead).
    #[test]
    fn realtime_step_0_waits_for_the_collector_except_without_one() {
        let waits = |p: &Plan| {
            relay(p)
                .args
                .iter()
                .any(|x| x.starts_with("expected_nodes:=") && x.contains("'/ftc_launch'"))
        };
        let rt = ["--mode", "realtime"];
        let p = try_plan(&rt, None).unwrap();
        assert!(p.collector_ready && waits(&p));
        assert!(
            !p.expected.contains(COLLECTOR),
            "the launcher waits for the nodes only"
        );
        let d = try_plan(&["--mode", "realtime", "--dry-run"], None).unwrap();
        assert!(!d.collector_ready && !waits(&d));
        let t = try_plan(&["--mode", "realtime", "-p", "start_time_ns:=1"], None).unwrap();
        assert!(!t.collector_ready && !waits(&t));
        let l = try_plan(&[], None).unwrap();
        assert!(!l.collector_ready && !waits(&l));
    }

    /// Every node the launcher starts gets the c it certified, exactly,
    /// and loads to the launcher's scenario but for the network radii; a
    /// dry-run graph has none (its nodes certify for themselves).
    #[test]
    fn nodes_get_the_certified_coupling_and_skip_the_certificate() {
        let p = try_plan(&[], Some(Path::new("/o/bag"))).unwrap();
        let repo = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
        let sc = Scenario::from_file(
            &ftc_params::ParamFile::load(&repo.join("params/paper.yaml")).unwrap(),
            &ftc_params::ParamMap::new(),
        )
        .unwrap();
        assert!(sc.radii.network.is_finite());
        for s in &p.specs {
            let given: Vec<&str> = s
                .args
                .iter()
                .filter_map(|x| x.strip_prefix("certified_coupling:="))
                .collect();
            assert_eq!(given.len(), 1, "{}", s.fqn);
            let setup = ftc_rosnode::setup::NodeSetup::from_args(s.role, s.args.clone())
                .unwrap_or_else(|e| panic!("{}: {e}", s.fqn));
            let n = &setup.scenario;
            assert_eq!(n.coupling.to_bits(), sc.coupling.to_bits(), "{}", s.fqn);
            assert_eq!(n.coupling_mode, sc.coupling_mode, "the file's mode");
            assert!(n.radii.network.is_nan(), "not certified again");
            assert_eq!(n.radii.consensus.to_bits(), sc.radii.consensus.to_bits());
            assert_eq!(n.k_gain, sc.k_gain);
        }
        let d = try_plan(&["--dry-run"], None).unwrap();
        assert!(d
            .specs
            .iter()
            .all(|s| !s.args.iter().any(|x| x.starts_with("certified_coupling:="))));
    }

    /// The run token each node is given (None: none).
    fn token(s: &NodeSpec) -> Option<&str> {
        s.args.iter().find_map(|x| x.strip_prefix("run_token:="))
    }

    #[test]
    fn the_relay_agents_and_controllers_share_a_fresh_run_token() {
        let p = try_plan(&[], Some(Path::new("/o/bag"))).unwrap();
        let t = token(relay(&p)).expect("the relay has a token");
        let n: u64 = t.parse().unwrap();
        assert!(n > 0 && n <= i64::MAX as u64, "{n}");
        for s in &p.specs {
            match s.role {
                Role::Netsim | Role::Agent | Role::Controller => {
                    assert_eq!(token(s), Some(t), "{}", s.fqn)
                }
                _ => assert_eq!(token(s), None, "{} needs no token", s.fqn),
            }
        }
        let q = try_plan(&[], None).unwrap();
        assert_ne!(token(relay(&q)), Some(t), "a fresh token per launch");
        assert_eq!(token(relay(&try_plan(&["--dry-run"], None).unwrap())), None);
        // Given by hand: every node has that one, and no other.
        let g = try_plan(&["-p", "run_token:=42"], None).unwrap();
        assert!(g.specs.iter().all(|s| s
            .args
            .iter()
            .filter(|x| x.starts_with("run_token:="))
            .count()
            == 1
            && token(s) == Some("42")));
    }

    #[test]
    fn the_recorder_and_expected_nodes_are_waited_for_but_not_for_a_last_step() {
        // The paper's 4 followers: 3N + 3 = 15 nodes.
        assert_eq!(try_plan(&[], None).unwrap().specs.len(), 15);
        let p = try_plan(&["--expect-node", "/mine"], Some(Path::new("/o/bag"))).unwrap();
        assert_eq!(p.specs.len(), 16);
        let rec = p.specs.iter().find(|s| s.fqn == RECORDER).unwrap();
        assert!(has(rec, "output_dir:=/o/bag"));
        assert!(has(relay(&p), "expected_nodes:=['/mine', '/recorder']"));
        assert_eq!(p.expected.len(), 17);
        assert_eq!(p.reporters.len(), 15);
        assert!(!p.reporters.iter().any(|n| n == RECORDER || n == "/mine"));
    }

    #[test]
    fn the_live_view_is_waited_for_but_not_for_a_last_step() {
        let p = try_plan(&["--live"], None).unwrap();
        let live = p.specs.iter().find(|s| s.fqn == LIVE).unwrap();
        assert_eq!(live.binary(), "live_node");
        assert!(has(live, "live_address:=127.0.0.1:8765"));
        assert!(has(live, "live_wait_clients:=0"));
        assert!(has(relay(&p), "expected_nodes:=['/foxglove']"));
        assert!(p.expected.contains(LIVE));
        assert!(!p.reporters.iter().any(|n| n == LIVE));
        let p = try_plan(
            &["--live", "0.0.0.0:9000", "--live-wait-clients", "2"],
            None,
        )
        .unwrap();
        let live = p.specs.iter().find(|s| s.fqn == LIVE).unwrap();
        assert!(has(live, "live_address:=0.0.0.0:9000"));
        assert!(has(live, "live_wait_clients:=2"));
        assert_eq!(role_of_binary("live_node"), Some(Role::Live));
        let e = try_plan(&["--live", "params/paper.yaml"], None)
            .err()
            .unwrap();
        assert!(e.contains("is not HOST:PORT"), "{e}");
    }

    #[test]
    fn realtime_step_0_is_fixed_once_the_graph_is_up_unless_given() {
        let p = try_plan(&["--mode", "realtime", "--stagger-ms", "0"], None).unwrap();
        // No start time before the launch: the relay fixes it on /ftc/start_time.
        assert_eq!(p.start_ns, None);
        assert!(p
            .specs
            .iter()
            .all(|s| !s.args.iter().any(|x| x.starts_with("start_time_ns:="))));
        assert!(has(relay(&p), "mode:=realtime"));
        assert!(!has(relay(&p), "collector:=/ftc_launch"));
        let t0 = 1_800_000_000_000_000_000u64;
        let p = try_plan(
            &["--mode", "realtime", "-p", &format!("start_time_ns:={t0}")],
            None,
        )
        .unwrap();
        assert_eq!(p.start_ns, Some(t0));
        assert!(has(relay(&p), &format!("start_time_ns:={t0}")));
    }

    #[test]
    fn group_agent_puts_each_agents_nodes_in_one_process() {
        let p = try_plan(&[], Some(Path::new("/o/bag"))).unwrap();
        let ps = processes(&p.specs, Grouping::Node, &[]);
        assert_eq!(ps.len(), 16);
        assert!(ps.iter().all(|x| x.nodes.len() == 1));
        assert_eq!(ps[1].name, "leader.agent");
        let ext = vec!["/follower_2/controller".to_string()];
        let ps = processes(&p.specs, Grouping::Agent, &ext);
        let names: Vec<&str> = ps.iter().map(|x| x.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "netsim",
                "leader",
                "follower_1",
                "follower_2",
                "follower_3",
                "follower_4",
                "recorder"
            ]
        );
        let fqns = |i: usize| ps[i].fqns().join(" ");
        assert_eq!(fqns(1), "/leader/agent /leader/observer");
        assert_eq!(fqns(3), "/follower_2/agent /follower_2/observer");
        assert_eq!(
            fqns(4),
            "/follower_3/agent /follower_3/observer /follower_3/controller"
        );
        // One `ftc host` with each node's own command line.
        let (program, args) = ps[4].command();
        assert_eq!(program, "ftc");
        assert_eq!(args[..3], ["host", "--node", "agent_node"]);
        let hosted = crate::host::split(&args[1..]).unwrap();
        assert_eq!(hosted.len(), 3);
        for ((role, a), n) in hosted.iter().zip(&ps[4].nodes) {
            assert_eq!((*role, a), (n.role, &n.args));
        }
        assert_eq!(ps[0].command(), ("netsim_node", p.specs[0].args.clone()));
    }

    #[test]
    fn the_live_view_beside_the_recorder_is_hosted_in_its_process() {
        let bag = Some(Path::new("/o/bag"));
        for group in [Grouping::Node, Grouping::Agent] {
            let p = try_plan(&["--live"], bag).unwrap();
            let ps = processes(&p.specs, group, &[]);
            let rec = ps.iter().find(|x| x.has(Role::Recorder)).unwrap();
            assert_eq!(rec.fqns(), ["/recorder", "/foxglove"]);
            assert_eq!(rec.name, "recorder");
            let (program, args) = rec.command();
            assert_eq!(program, "ftc");
            let hosted = crate::host::split(&args[1..]).unwrap();
            assert_eq!(hosted[1].0, Role::Live);
            assert!(hosted[1].1.iter().any(|a| a == "live_source:=recorder"));
            assert!(!ps
                .iter()
                .any(|x| x.has(Role::Live) && !x.has(Role::Recorder)));
        }
        // No recorder, or one of some topics only: the live view reads for itself, alone.
        for (args, bag) in [
            (&["--live"][..], None),
            (&["--live", "--record-regex", "/leader/.*"][..], bag),
        ] {
            let p = try_plan(args, bag).unwrap();
            let live = p.specs.iter().find(|s| s.fqn == LIVE).unwrap();
            assert!(!hosted_by_recorder(live), "{args:?}");
            let ps = processes(&p.specs, Grouping::Node, &[]);
            assert!(ps.iter().any(|x| x.fqns() == ["/foxglove"]), "{args:?}");
        }
    }

    #[test]
    fn sim_time_in_lockstep_and_an_unknown_external_node_are_refused() {
        let e = try_plan(&["--use-sim-time"], None).err().unwrap();
        assert!(e.contains("--use-sim-time needs --mode realtime"), "{e}");
        let e = try_plan(&["--external", "/nope"], None).err().unwrap();
        assert!(
            e.contains("--external /nope: the graph has no such node"),
            "{e}"
        );
        let p = try_plan(&["--external", "/follower_2/controller"], None).unwrap();
        assert!(!p.reporters.iter().any(|n| n == "/follower_2/controller"));
    }
}
