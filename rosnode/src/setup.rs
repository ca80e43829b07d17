//! From a node's command line to what it runs: which node (role, agent,
//! namespace, name), the scenario, the run mode.

use std::path::PathBuf;

use ftc_params::{agent_namespace, ParamFile, ParamMap, ParamValue, Scenario};

use crate::args::{Remap, RosArgs};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Agent,
    Observer,
    Controller,
    Netsim,
    Recorder,
    /// The live view (`live_node`, a Foxglove WebSocket server).
    Live,
}

impl Role {
    pub fn default_name(&self) -> &'static str {
        match self {
            Role::Agent => "agent",
            Role::Observer => "observer",
            Role::Controller => "controller",
            Role::Netsim => "netsim",
            Role::Recorder => "recorder",
            Role::Live => "foxglove",
        }
    }

    /// A node that only watches the graph (the live view): its failure
    /// stops neither the nodes of its process nor the run.
    pub fn only_watches(&self) -> bool {
        match self {
            Role::Live => true,
            Role::Agent | Role::Observer | Role::Controller | Role::Netsim | Role::Recorder => {
                false
            }
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// A coordinator advances the step when every node has finished it.
    Lockstep,
    /// Each node on its own timer of period `period_ms` (or on /clock with
    /// use_sim_time).
    Realtime,
}

impl Mode {
    pub fn name(&self) -> &'static str {
        match self {
            Mode::Lockstep => "lockstep",
            Mode::Realtime => "realtime",
        }
    }
}

/// Everything a node needs to start.
#[derive(Debug, Clone)]
pub struct NodeSetup {
    pub role: Role,
    /// The agent (0 = leader) the node belongs to; None for the relay.
    pub agent: Option<usize>,
    pub namespace: String,
    pub name: String,
    pub remaps: Vec<Remap>,
    /// Shared by the nodes of one process that load the same scenario
    /// ([`scenario_once`]): a 256-follower container holds one copy, not 771.
    pub scenario: std::sync::Arc<Scenario>,
    /// The parameters that apply to this node (file sections and -p), for
    /// declaring them.
    pub params: ParamMap,
    pub mode: Mode,
    /// Realtime: wall-clock period.
    pub period_ms: f64,
    /// Realtime: the wall-clock time (ns since the Unix epoch) of step 0.
    pub start_time_ns: Option<u64>,
    /// Follow /clock instead of the wall clock (realtime mode).
    pub use_sim_time: bool,
    pub log_level: log::LevelFilter,
    pub params_files: Vec<PathBuf>,
    /// Period of `/diagnostics` (and of READY until the first step, and of
    /// the republish-on-stall check): `diagnostics_period_ms`.
    pub diagnostics_period_ms: u64,
    /// How long the node waits after start-up before it announces READY.
    pub start_delay_ms: u64,
    /// The run's token (`-p run_token:=T`, from `ftc launch`): the relay
    /// writes it in its deliveries, agents and controllers accept only
    /// deliveries that carry it. Not declared as a ROS parameter (no
    /// parameter service gives it away). None: no token, any sender.
    pub run_token: Option<u64>,
}

impl NodeSetup {
    pub fn diagnostics_period(&self) -> std::time::Duration {
        std::time::Duration::from_millis(self.diagnostics_period_ms)
    }

    pub fn fqn(&self) -> String {
        if self.namespace == "/" {
            format!("/{}", self.name)
        } else {
            format!("{}/{}", self.namespace, self.name)
        }
    }

    /// The agent's frame id (`leader`, `follower_3`) or the node name.
    pub fn frame_id(&self) -> String {
        match self.agent {
            Some(i) => ftc_params::agent_name(i),
            None => self.name.clone(),
        }
    }

    /// Parses a node's command line (after the program name).
    pub fn from_args(role: Role, argv: Vec<String>) -> Result<NodeSetup, String> {
        let args = RosArgs::parse(argv).map_err(|e| e.to_string())?;
        if let Some(extra) = args.program.first() {
            return Err(format!(
                "unexpected argument '{extra}'; node options go after --ros-args (e.g. --ros-args --params-file scenario.yaml -p agent:=1)"
            ));
        }
        NodeSetup::from_ros_args(role, &args)
    }

    pub fn from_ros_args(role: Role, args: &RosArgs) -> Result<NodeSetup, String> {
        let (file, overrides) = load_params(args)?;
        let agent = agent_of(role, &file, &overrides, args)?;
        let namespace = args.namespace.clone().unwrap_or_else(|| match agent {
            Some(i) => agent_namespace(i),
            None => "/".to_string(),
        });
        let name = args
            .node_name
            .clone()
            .unwrap_or_else(|| role.default_name().to_string());
        let fqn = if namespace == "/" {
            format!("/{name}")
        } else {
            format!("{namespace}/{name}")
        };
        let scenario = scenario_once(&file, &overrides)?;
        check_agent(role, agent, &scenario)?;
        let mut params = file.resolve(&fqn);
        for (k, v) in &overrides {
            params.insert(k.clone(), v.clone());
        }
        let run = read_run_options(role, &params, &scenario)?;
        Ok(NodeSetup {
            role,
            agent,
            namespace,
            name,
            remaps: args.remaps.clone(),
            scenario,
            params,
            mode: run.mode,
            period_ms: run.period_ms,
            start_time_ns: run.start_time_ns,
            use_sim_time: run.use_sim_time,
            log_level: args.log_level.unwrap_or(log::LevelFilter::Info),
            params_files: args.params_files.clone(),
            diagnostics_period_ms: run.diagnostics_period_ms,
            start_delay_ms: run.start_delay_ms,
            run_token: run.run_token,
        })
    }
}

/// A parameter file, parsed once per process for each text it has had: the
/// nodes of one process (`--container`, `ftc host`) share their scenario
/// file, and parsing it (hundreds of nodes, a scenario of tens of KB) was
/// the largest part of their set-up. The file is read every time, so a file
/// changed between two nodes is parsed again; errors are not kept.
fn parse_once(path: &std::path::Path) -> Result<ParamFile, String> {
    type Parsed = std::collections::HashMap<(PathBuf, String), ParamFile>;
    static PARSED: std::sync::Mutex<Option<Parsed>> = std::sync::Mutex::new(None);
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| {
        ftc_params::ParamError::new(&shown, format!("cannot be read: {e}")).to_string()
    })?;
    let key = (path.to_path_buf(), text);
    let mut parsed = PARSED.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(f) = parsed.as_ref().and_then(|m| m.get(&key)) {
        return Ok(f.clone());
    }
    let f = ParamFile::parse(&key.1, &shown).map_err(|e| e.to_string())?;
    parsed
        .get_or_insert_with(Default::default)
        .insert(key, f.clone());
    Ok(f)
}

/// The scenario of `file` and `overrides`, built once per process for each
/// file and set of overrides that enter it: the nodes of a container
/// (`--container`, hundreds of them) all load the same scenario, and
/// building it (its checks, the Laplacian's eigenvalues, the loop's
/// radii) was most of their set-up (75% of the container's CPU until its
/// 771 nodes of 256 followers were up). What only a node reads (the
/// run-time parameters `agent`, `mode`, `run_token`, ...: the scenario
/// only allows them, [`ftc_params::scenario::RUNTIME_PARAMS`]) and the
/// `resume.*` state of a respawned node are left out of the key;
/// `certified_coupling`, which the scenario takes as its coupling, is in
/// it. Errors are not kept.
fn scenario_once(
    file: &ParamFile,
    overrides: &ParamMap,
) -> Result<std::sync::Arc<Scenario>, String> {
    use ftc_params::scenario::{CERTIFIED_COUPLING, RUNTIME_PARAMS};
    type Built = Vec<(ParamFile, ParamMap, std::sync::Arc<Scenario>)>;
    /// Distinct scenarios kept (a process loads one, or a few).
    const KEEP: usize = 8;
    static BUILT: std::sync::Mutex<Built> = std::sync::Mutex::new(Vec::new());
    let enters = |k: &str| {
        k == CERTIFIED_COUPLING || !(RUNTIME_PARAMS.contains(&k) || k.starts_with("resume."))
    };
    let key: ParamMap = overrides
        .iter()
        .filter(|(k, _)| enters(k))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    {
        let built = BUILT.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, _, sc)) = built.iter().find(|(f, o, _)| f == file && *o == key) {
            return Ok(sc.clone());
        }
    }
    let sc = std::sync::Arc::new(Scenario::from_file(file, &key).map_err(|e| e.to_string())?);
    let mut built = BUILT.lock().unwrap_or_else(|e| e.into_inner());
    if built.len() == KEEP {
        built.remove(0);
    }
    built.push((file.clone(), key, sc.clone()));
    Ok(sc)
}

/// The parameter files (their sections in order) and the `-p` overrides.
fn load_params(args: &RosArgs) -> Result<(ParamFile, ParamMap), String> {
    if args.params_files.is_empty() {
        return Err("no scenario: give --ros-args --params-file SCENARIO.yaml".to_string());
    }
    let mut file = ParamFile::default();
    for p in &args.params_files {
        let f = parse_once(p)?;
        file.sections.extend(f.sections);
    }
    let mut overrides = ParamMap::new();
    for (k, v) in &args.params {
        overrides.insert(k.clone(), v.clone());
    }
    Ok((file, overrides))
}

/// Which agent? `-p agent:=i`, else the namespace (/leader, /follower_i);
/// none for the relay and the recorder.
fn agent_of(
    role: Role,
    file: &ParamFile,
    overrides: &ParamMap,
    args: &RosArgs,
) -> Result<Option<usize>, String> {
    if matches!(role, Role::Netsim | Role::Recorder | Role::Live) {
        return Ok(None);
    }
    let from_param = match file_or_override(file, overrides, args, "agent") {
        Some(ParamValue::Integer(i)) if i >= 0 => Some(i as usize),
        Some(v) => {
            return Err(format!(
                "parameter 'agent': value {v} is not an agent id (0 = leader, 1..N)"
            ))
        }
        None => None,
    };
    let from_ns = args.namespace.as_deref().and_then(agent_from_namespace);
    match (from_param, from_ns) {
        (Some(a), _) => Ok(Some(a)),
        (None, Some(a)) => Ok(Some(a)),
        (None, None) => {
            Err("which agent? give -p agent:=<i> or -r __ns:=/leader or /follower_<i>".to_string())
        }
    }
}

/// The agent is one of the scenario's, and has the node's role.
fn check_agent(role: Role, agent: Option<usize>, scenario: &Scenario) -> Result<(), String> {
    if let Some(a) = agent {
        if a > scenario.dims.followers {
            return Err(format!(
                "parameter 'agent': value {a} names no agent; the scenario has agents 0..={}",
                scenario.dims.followers
            ));
        }
        if role == Role::Controller && a == 0 {
            return Err("parameter 'agent': the leader (0) has no controller".to_string());
        }
    }
    Ok(())
}

/// The parameter of the run's token ([`NodeSetup::run_token`]).
pub const RUN_TOKEN: &str = "run_token";

/// How the node runs: the run-time parameters of `NodeSetup`.
struct RunOptions {
    mode: Mode,
    period_ms: f64,
    start_time_ns: Option<u64>,
    use_sim_time: bool,
    diagnostics_period_ms: u64,
    start_delay_ms: u64,
    run_token: Option<u64>,
}

/// The run-time parameters that apply to this node (`params`: its file
/// sections and -p), checked; `role` must match the binary's.
fn read_run_options(
    role: Role,
    params: &ParamMap,
    scenario: &Scenario,
) -> Result<RunOptions, String> {
    let mode = match params.get("mode") {
        None => Mode::Lockstep,
        Some(ParamValue::String(s)) if s == "lockstep" => Mode::Lockstep,
        Some(ParamValue::String(s)) if s == "realtime" => Mode::Realtime,
        Some(v) => {
            return Err(format!(
                "parameter 'mode': value {v} is not lockstep or realtime"
            ))
        }
    };
    let period_ms = match params.get("period_ms") {
        None => scenario.sample_time * 1000.0,
        Some(ParamValue::Double(d)) if *d > 0.0 && d.is_finite() => *d,
        Some(ParamValue::Integer(i)) if *i > 0 => *i as f64,
        Some(v) => {
            return Err(format!(
                "parameter 'period_ms': value {v} must be a number > 0"
            ))
        }
    };
    let start_time_ns = match params.get("start_time_ns") {
        None => None,
        Some(ParamValue::Integer(i)) if *i > 0 => Some(*i as u64),
        Some(v) => {
            return Err(format!(
                "parameter 'start_time_ns': value {v} must be an integer > 0 (ns since the epoch)"
            ))
        }
    };
    let use_sim_time = match params.get("use_sim_time") {
        None => false,
        Some(ParamValue::Bool(b)) => *b,
        Some(v) => {
            return Err(format!(
                "parameter 'use_sim_time': value {v} must be true or false"
            ))
        }
    };
    if let Some(v) = params.get("role") {
        if *v != ParamValue::String(role.default_name().to_string()) {
            return Err(format!(
                "parameter 'role': value {v} is not this node's role ({}); the binary decides \
                 the role (agent_node, observer_node, ...): remove the parameter or set it to {}",
                role.default_name(),
                role.default_name()
            ));
        }
    }
    let diagnostics_period_ms = match params.get("diagnostics_period_ms") {
        None => 1000,
        Some(ParamValue::Integer(i)) if *i > 0 => *i as u64,
        Some(v) => {
            return Err(format!(
                "parameter 'diagnostics_period_ms': value {v} must be an integer > 0 (ms)"
            ))
        }
    };
    let start_delay_ms = match params.get("start_delay_ms") {
        None => 0,
        Some(ParamValue::Integer(i)) if *i >= 0 => *i as u64,
        Some(v) => {
            return Err(format!(
                "parameter 'start_delay_ms': value {v} must be an integer >= 0 (ms)"
            ))
        }
    };
    let run_token = match params.get(RUN_TOKEN) {
        None | Some(ParamValue::Integer(0)) => None,
        Some(ParamValue::Integer(i)) if *i > 0 => Some(*i as u64),
        Some(_) => {
            // The value is not echoed: it may be a mistyped token.
            return Err(format!(
                "parameter '{RUN_TOKEN}': must be an integer in 1..=2^63-1 (0: no token)"
            ));
        }
    };
    Ok(RunOptions {
        mode,
        period_ms,
        start_time_ns,
        use_sim_time,
        diagnostics_period_ms,
        start_delay_ms,
        run_token,
    })
}

fn file_or_override(
    file: &ParamFile,
    overrides: &ParamMap,
    args: &RosArgs,
    name: &str,
) -> Option<ParamValue> {
    if let Some(v) = overrides.get(name) {
        return Some(v.clone());
    }
    // Sections for this node's namespace may set it too.
    let ns = args.namespace.clone().unwrap_or_default();
    let fqn = format!("{ns}/{}", args.node_name.clone().unwrap_or_default());
    file.resolve(&fqn).get(name).cloned()
}

/// `/leader` -> 0, `/follower_3` -> 3.
pub fn agent_from_namespace(ns: &str) -> Option<usize> {
    let last = ns.trim_end_matches('/').rsplit('/').next()?;
    if last == "leader" {
        return Some(0);
    }
    last.strip_prefix("follower_")?
        .parse::<usize>()
        .ok()
        .filter(|i| *i >= 1)
}

impl NodeSetup {
    /// The step a respawned node continues after (`-p resume.step:=s`,
    /// given by the launcher): s is the last step it had completed.
    pub fn resume_step(&self) -> Option<u64> {
        match self.params.get("resume.step") {
            Some(ParamValue::Integer(i)) if *i >= 0 => Some(*i as u64),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn a_parameter_file_is_parsed_once_per_text_and_read_every_time() {
        let dir = std::env::temp_dir().join(format!("ftc-parse-once-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("s.yaml");
        std::fs::write(&f, "/**:\n  ros__parameters:\n    steps: 10\n").unwrap();
        let a = parse_once(&f).unwrap();
        assert_eq!(parse_once(&f).unwrap(), a);
        assert_eq!(a, ParamFile::load(&f).unwrap());
        std::fs::write(&f, "/**:\n  ros__parameters:\n    steps: 20\n").unwrap();
        let b = parse_once(&f).unwrap();
        assert_ne!(a, b, "a changed file was not parsed again");
        assert_eq!(b, ParamFile::load(&f).unwrap());
        std::fs::write(&f, "/**: [unclosed").unwrap();
        assert!(parse_once(&f).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
        let e = parse_once(&f).unwrap_err();
        assert!(e.contains("cannot be read"), "{e}");
    }
    use super::*;

    fn paper() -> String {
        format!("{}/../params/paper.yaml", env!("CARGO_MANIFEST_DIR"))
    }

    fn argv(s: &str) -> Vec<String> {
        s.split_whitespace().map(String::from).collect()
    }

    /// Nodes that differ only in what the scenario does not read share one
    /// build of it and get the scenario each would have built alone; an
    /// override that enters the scenario builds another.
    #[test]
    fn the_scenario_is_built_once_for_what_enters_it() {
        let file = ParamFile::load(std::path::Path::new(&paper())).unwrap();
        let with = |pairs: &[(&str, ParamValue)]| -> ParamMap {
            pairs
                .iter()
                .map(|(k, v)| (k.to_string(), v.clone()))
                .collect()
        };
        let plain = with(&[]);
        let node = with(&[
            ("agent", ParamValue::Integer(2)),
            ("mode", ParamValue::String("realtime".into())),
            ("run_token", ParamValue::Integer(77)),
            ("resume.step", ParamValue::Integer(40)),
        ]);
        let alone = |o: &ParamMap| Scenario::from_file(&file, o).unwrap();
        let a = scenario_once(&file, &plain).unwrap();
        let b = scenario_once(&file, &node).unwrap();
        for sc in [&a, &b] {
            let own = alone(&node);
            assert_eq!(sc.coupling, own.coupling);
            assert_eq!(sc.steps, own.steps);
            assert_eq!(format!("{:?}", sc.dims), format!("{:?}", own.dims));
        }
        // One copy in memory for both (a container's nodes share it).
        assert!(std::sync::Arc::ptr_eq(&a, &b));
        let steps = with(&[("steps", ParamValue::Integer(17))]);
        let s17 = scenario_once(&file, &steps).unwrap();
        assert_eq!(s17.steps, 17);
        assert!(!std::sync::Arc::ptr_eq(&a, &s17));
        let c = with(&[("certified_coupling", ParamValue::Double(0.25))]);
        let sc = scenario_once(&file, &c).unwrap();
        assert_eq!(sc.coupling, 0.25);
        assert_eq!(sc.coupling, alone(&c).coupling);
        let bad = with(&[("steps", ParamValue::Integer(0))]);
        assert!(scenario_once(&file, &bad).is_err());
    }

    #[test]
    fn identity_from_namespace_or_parameter() {
        let s = NodeSetup::from_args(
            Role::Observer,
            argv(&format!(
                "--ros-args --params-file {} -r __ns:=/follower_3",
                paper()
            )),
        )
        .unwrap();
        assert_eq!(
            (s.agent, s.fqn().as_str()),
            (Some(3), "/follower_3/observer")
        );
        let s = NodeSetup::from_args(
            Role::Agent,
            argv(&format!("--ros-args --params-file {} -p agent:=0", paper())),
        )
        .unwrap();
        assert_eq!(s.fqn(), "/leader/agent");
        let s = NodeSetup::from_args(
            Role::Netsim,
            argv(&format!("--ros-args --params-file {}", paper())),
        )
        .unwrap();
        assert_eq!(s.fqn(), "/netsim");
    }

    #[test]
    fn bad_setups_are_refused_with_reasons() {
        let e = NodeSetup::from_args(Role::Observer, argv("--ros-args -p agent:=1")).unwrap_err();
        assert!(e.contains("--params-file"), "{e}");
        // (role, arguments with {} for the paper's file, what the error names)
        let cases: &[(Role, &str, &[&str])] = &[
            (
                Role::Observer,
                "--ros-args --params-file {}",
                &["which agent"],
            ),
            (
                Role::Observer,
                "--ros-args --params-file {} -p agent:=9",
                &["names no agent"],
            ),
            (
                Role::Controller,
                "--ros-args --params-file {} -p agent:=0",
                &["no controller"],
            ),
            (
                Role::Agent,
                "--ros-args --params-file {} -p agent:=1 -p mode:=fast",
                &["'mode'"],
            ),
            (
                Role::Agent,
                "stray --ros-args --params-file {}",
                &["unexpected argument"],
            ),
            (
                Role::Agent,
                "--ros-args --params-file {} -p agent:=1 -p trigger.eps:=-1.0",
                &["trigger.eps"],
            ),
            (
                Role::Agent,
                "--ros-args --params-file {} -p agent:=1 -p role:=observer",
                &["'role'", "(agent)"],
            ),
            (
                Role::Agent,
                "--ros-args --params-file {} -p agent:=1 -p diagnostics_period_ms:=0",
                &["'diagnostics_period_ms'"],
            ),
        ];
        for (role, args, want) in cases {
            let e = NodeSetup::from_args(*role, argv(&args.replace("{}", &paper()))).unwrap_err();
            assert!(want.iter().all(|w| e.contains(w)), "{e}");
        }
    }

    #[test]
    fn run_time_parameters() {
        let s = NodeSetup::from_args(
            Role::Agent,
            argv(&format!(
                "--ros-args --params-file {} -p agent:=1 -p role:=agent \
                 -p diagnostics_period_ms:=250 -p start_delay_ms:=40",
                paper()
            )),
        )
        .unwrap();
        assert_eq!((s.diagnostics_period_ms, s.start_delay_ms), (250, 40));
        let s = NodeSetup::from_args(
            Role::Agent,
            argv(&format!("--ros-args --params-file {} -p agent:=1", paper())),
        )
        .unwrap();
        assert_eq!((s.diagnostics_period_ms, s.start_delay_ms), (1000, 0));
    }

    #[test]
    fn namespaces_to_agents() {
        assert_eq!(agent_from_namespace("/leader"), Some(0));
        assert_eq!(agent_from_namespace("/follower_12"), Some(12));
        assert_eq!(agent_from_namespace("/robots/follower_2"), Some(2));
        assert_eq!(agent_from_namespace("/follower_0"), None);
        assert_eq!(agent_from_namespace("/x"), None);
    }
}
