//! `ftc bench`: agent-steps per second of the reference simulation on a
//! ring of N followers (see `ftc_sim::ring`), one core, no recording.

use std::process::ExitCode;
use std::time::Instant;

use clap::Args;

#[derive(Args)]
pub struct BenchArgs {
    /// Number of followers on the ring.
    #[arg(long, default_value_t = 1000)]
    followers: usize,
    /// Steps per run.
    #[arg(long, default_value_t = 2000)]
    steps: u64,
    /// Runs; the median is reported.
    #[arg(long, default_value_t = 5)]
    repeat: usize,
    /// Write the ring scenario, validated, as JSON to this file (for the
    /// numpy baseline) and exit.
    #[arg(long)]
    write_scenario: Option<std::path::PathBuf>,
}

pub fn run(a: BenchArgs) -> ExitCode {
    if a.followers < 2 {
        eprintln!("error: --followers must be >= 2");
        return ExitCode::from(2);
    }
    let t0 = Instant::now();
    let sc = match ftc_sim::ring::ring_scenario(a.followers, a.steps) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if let Some(path) = &a.write_scenario {
        let text =
            serde_json::to_string_pretty(&ftc_sim::export::scenario_json(&sc)).expect("json");
        if let Err(e) = std::fs::write(path, text) {
            eprintln!("error: cannot write {}: {e}", path.display());
            return ExitCode::from(1);
        }
        return ExitCode::SUCCESS;
    }
    eprintln!(
        "ring of {} followers, {} steps, set-up (validation) {:.2} s; {}",
        a.followers,
        a.steps,
        t0.elapsed().as_secs_f64(),
        sc.coupling_note()
    );
    let agent_steps = (sc.dims.agents() as u64 * a.steps) as f64;
    let mut rates = Vec::new();
    let mut rate_tx = 0.0;
    for _ in 0..a.repeat.max(1) {
        let mut sim = ftc_sim::build(&sc, ftc_sim::NoRecorder);
        // Only the step loop is timed; building the agents is set-up.
        let t = Instant::now();
        sim.run_steps(a.steps);
        let dt = t.elapsed().as_secs_f64();
        let summary = sim.summary();
        rates.push(agent_steps / dt);
        rate_tx = summary.overall.transmission_rate;
    }
    rates.sort_by(|a, b| a.total_cmp(b));
    let median = rates[rates.len() / 2];
    println!(
        "runs: {}, agent-steps per run: {}, follower transmission rate: {:.1}%, best: {:.3e}",
        rates.len(),
        agent_steps,
        100.0 * rate_tx,
        rates[rates.len() - 1]
    );
    println!("agent-steps/s: {median:.0}");
    ExitCode::SUCCESS
}

/// `ftc bench-dds`: lockstep steps per second of a scenario over DDS, in
/// separate processes and in one container, and the relay's latency; with
/// `--scale`, realtime runs of generated scenarios of N followers per
/// grouping (see `bench_scale.rs`).
#[derive(Args)]
pub struct DdsBenchArgs {
    /// The scenario to run (with --scale: the lockstep runs' scenario).
    #[arg(long, default_value = "params/paper.yaml")]
    pub scenario: std::path::PathBuf,
    /// Steps per run (default 2000; with --scale 1000).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Runs per configuration; the median is reported (default 3; with --scale 1).
    #[arg(long)]
    pub repeat: Option<usize>,
    /// Pings through the relay for the latency measurement.
    #[arg(long, default_value_t = 2000)]
    pings: usize,
    /// Only the latency measurement (no lockstep runs).
    #[arg(long)]
    latency_only: bool,
    /// The latency measurement plain and with DDS Security, alternating,
    /// `--repeat` times each: the secure one with a keystore of the
    /// scenario (`ftc keystore`, plus the bench's two enclaves) in a
    /// temporary directory, the relay and both participants authenticated
    /// and encrypted. Needs the `security` build.
    #[arg(long)]
    secure: bool,
    /// For each grouping and N: a ring-with-chords scenario of N followers
    /// run realtime (deadline misses, late deliveries, time until READY,
    /// CPU per step, RSS per process); then the lockstep steps/s of
    /// --scenario per grouping, with and without the recorder.
    #[arg(long)]
    pub scale: bool,
    /// --scale: the numbers of followers.
    #[arg(long, value_delimiter = ',', default_value = "4,16,32,64")]
    pub sizes: Vec<usize>,
    /// --scale: the groupings (node: a process per node, agent: a process
    /// per agent, container: one process).
    #[arg(long, value_delimiter = ',', value_enum, default_values_t = Group::ALL)]
    pub groups: Vec<Group>,
    /// --scale: the realtime period in milliseconds.
    #[arg(long, default_value_t = 10.0)]
    pub period_ms: f64,
    /// --scale: the base scenario of the generated ones (`ftc scenario BASE`).
    #[arg(long, default_value = "params/paper_tuned.yaml")]
    pub base: std::path::PathBuf,
    /// --scale: the leader pins every K-th follower.
    #[arg(long, default_value_t = 4)]
    pub pin_every: usize,
    /// --scale: seconds a realtime run may take until every node is READY
    /// (`ftc launch --discovery-timeout`); a run is stopped after this,
    /// three times its steps and 60 s.
    #[arg(long, default_value_t = 60.0)]
    pub discovery_timeout: f64,
    /// --scale: run the recorder in the realtime runs too.
    #[arg(long)]
    pub record: bool,
    /// --scale: `ftc launch --stagger-ms` (default: the launcher's).
    #[arg(long)]
    pub stagger_ms: Option<u64>,
    /// --scale: no lockstep runs.
    #[arg(long)]
    pub no_lockstep: bool,
    /// --scale: the realtime container runs with `ftc launch --threads N`
    /// (the agents' nodes on N worker threads; 0: all on one thread, as
    /// `ftc launch --container` by default).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub container_threads: usize,
    /// --scale: where to write scale.json, scale.png, the scenarios and the runs.
    #[arg(long, default_value = "out/bench-scale")]
    pub out: std::path::PathBuf,
}

impl DdsBenchArgs {
    pub fn steps(&self) -> u64 {
        self.steps.unwrap_or(if self.scale { 1000 } else { 2000 })
    }

    pub fn repeat(&self) -> usize {
        self.repeat.unwrap_or(if self.scale { 1 } else { 3 }).max(1)
    }
}

/// How `ftc launch` groups the nodes into processes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Group {
    /// `--group node`: a process per node.
    Node,
    /// `--group agent`: a process per agent.
    Agent,
    /// `--container`: every node in the launcher's process.
    Container,
}

impl Group {
    pub const ALL: [Group; 3] = [Group::Node, Group::Agent, Group::Container];

    pub fn name(self) -> &'static str {
        match self {
            Group::Node => "node",
            Group::Agent => "agent",
            Group::Container => "container",
        }
    }

    pub fn launch_args(self) -> &'static [&'static str] {
        match self {
            Group::Node => &["--group", "node"],
            Group::Agent => &["--group", "agent"],
            Group::Container => &["--container"],
        }
    }
}

pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Lockstep steps/s of `--scenario` with `group`, with or without the
/// recorder, and the largest resident-memory growth after step 1000.
pub fn launch_rate(
    a: &DdsBenchArgs,
    group: Group,
    record: bool,
    domain: u16,
) -> Result<(f64, Growth), String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let dir = std::env::temp_dir().join(format!(
        "ftc-bench-dds-{}-{}",
        std::process::id(),
        group.name()
    ));
    let mut cmd = std::process::Command::new(exe);
    cmd.arg("launch")
        .arg(&a.scenario)
        .args([
            "--mode",
            "lockstep",
            "-q",
            "--steps",
            &a.steps().to_string(),
            "--out",
        ])
        .arg(&dir)
        .args(group.launch_args());
    if !record {
        cmd.arg("--no-record");
    }
    let out = cmd
        .env("ROS_DOMAIN_ID", domain.to_string())
        .output()
        .map_err(|e| e.to_string())?;
    if !out.status.success() {
        return Err(format!(
            "ftc launch failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let l: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("launch.json")).map_err(|e| e.to_string())?,
    )
    .map_err(|e| e.to_string())?;
    let _ = std::fs::remove_dir_all(&dir);
    let rate = l["steps_per_second"]
        .as_f64()
        .ok_or_else(|| "no steps_per_second".to_string())?;
    Ok((rate, rss_growth(&l)))
}

/// The largest growth of a node process's resident memory from step 1000
/// to the end of a run, relative to step 1000, and the process; then the
/// launcher's (the collector holds every row of the run until it writes
/// trajectory.csv, so it grows with the steps by design; in a container it
/// holds every node as well). From `launch.json`'s `resources`; None for
/// runs of 1000 steps or fewer.
type Growth = (Option<(f64, String)>, Option<f64>);

fn rss_growth(l: &serde_json::Value) -> Growth {
    let Some(procs) = l["resources"]["processes"].as_array() else {
        return (None, None);
    };
    let growth = |p: &serde_json::Value| {
        let (at, end) = (p["rss_kb_step1000"].as_f64()?, p["rss_kb_end"].as_f64()?);
        Some((end - at) / at.max(1.0))
    };
    let launcher = |p: &&serde_json::Value| p["name"] == "launcher";
    let nodes = procs
        .iter()
        .filter(|p| !launcher(p))
        .filter_map(|p| Some((growth(p)?, p["name"].as_str()?.to_string())))
        .max_by(|a, b| a.0.total_cmp(&b.0));
    (nodes, procs.iter().find(launcher).and_then(growth))
}

/// The larger of two growths, part by part.
fn larger(a: Growth, b: Growth) -> Growth {
    let nodes =
        a.0.into_iter()
            .chain(b.0)
            .max_by(|x, y| x.0.total_cmp(&y.0));
    (nodes, a.1.into_iter().chain(b.1).reduce(f64::max))
}

pub fn run_dds(a: DdsBenchArgs) -> ExitCode {
    if a.scale {
        return crate::bench_scale::run(&a);
    }
    let domain = ftc_rosnode::domain_id().unwrap_or(0);
    let mut report = Vec::new();
    // The graph as `ftc launch --out` runs it (with the recorder writing
    // the bag), and without the recorder (the control graph alone).
    let configs: &[(bool, bool)] = if a.latency_only {
        &[]
    } else {
        &[(false, true), (false, false), (true, true), (true, false)]
    };
    for &(container, record) in configs {
        match lockstep_config(&a, container, record, domain) {
            Ok(rate) => report.push(rate),
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(1);
            }
        }
    }
    let ks = if a.secure {
        match bench_keystore(&a) {
            Ok(k) => Some(k),
            Err(e) => {
                eprintln!("error: --secure: {e}");
                return ExitCode::from(1);
            }
        }
    } else {
        None
    };
    // Plain, or plain and secure alternating.
    let rounds: Vec<Option<&std::path::Path>> = match &ks {
        None => vec![None],
        Some(k) => (0..a.repeat())
            .flat_map(|_| [None, Some(k.as_path())])
            .collect(),
    };
    let mut added: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    for sec in rounds {
        let which = if sec.is_some() { "secure" } else { "plain" };
        let mut lat = match relay_latency(&a, domain, sec) {
            Ok(l) => l,
            Err(e) => {
                eprintln!("error: relay latency ({which}): {e}");
                if let Some(k) = &ks {
                    let _ = std::fs::remove_dir_all(k);
                }
                return ExitCode::from(1);
            }
        };
        let tag = if ks.is_some() {
            format!(" [{which}]")
        } else {
            String::new()
        };
        let p50 = print_latency(&mut lat, &tag);
        added[usize::from(sec.is_some())].push(p50);
    }
    if let Some(k) = &ks {
        let _ = std::fs::remove_dir_all(k);
        println!(
            "relay's added latency p50 (us), median of {} runs each: plain {:.0}, secure {:.0}",
            a.repeat(),
            median(added[0].clone()),
            median(added[1].clone())
        );
    }
    println!(
        "machine: {} cores, {}",
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(0),
        cpu_model()
    );
    ExitCode::SUCCESS
}

/// The lockstep runs of one configuration (`--repeat` of them): prints
/// their rate and memory growth; the median rate.
fn lockstep_config(
    a: &DdsBenchArgs,
    container: bool,
    record: bool,
    domain: u16,
) -> Result<f64, String> {
    let (mut rates, mut growth): (_, Growth) = (Vec::new(), (None, None));
    let group = if container {
        Group::Container
    } else {
        Group::Node
    };
    for _ in 0..a.repeat() {
        let (r, g) = launch_rate(a, group, record, domain)?;
        rates.push(r);
        growth = larger(growth, g);
    }
    let label = format!(
        "{}, {}",
        if container { "container" } else { "processes" },
        if record { "recorder on" } else { "no recorder" }
    );
    println!(
        "lockstep steps/s ({label}): {:.0} (runs: {:?})",
        median(rates.clone()),
        rates.iter().map(|r| r.round()).collect::<Vec<_>>()
    );
    if let Some((g, name)) = &growth.0 {
        println!(
            "  resident memory from step 1000 to the end ({label}): node processes at most {:+.1}% ({name})",
            100.0 * g
        );
    }
    if let Some(g) = growth.1 {
        println!(
            "  resident memory from step 1000 to the end ({label}): the launcher {:+.1}% (the collector{})",
            100.0 * g,
            if container { ", and every node: it holds them" } else { "" }
        );
    }
    Ok(median(rates))
}

/// Prints the two paths' latency quantiles and the relay's added part;
/// the added p50.
fn print_latency(lat: &mut Latency, tag: &str) -> f64 {
    lat.relay.sort_by(|x, y| x.total_cmp(y));
    lat.direct.sort_by(|x, y| x.total_cmp(y));
    // Quantile of a sorted sample.
    let q = |v: &[f64], p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    for (label, v) in [
        ("through the relay (2 DDS hops)", &lat.relay),
        ("direct, no relay (1 DDS hop)", &lat.direct),
    ] {
        println!(
            "latency {label}{tag} (us): p50 {:.0}, p90 {:.0}, p99 {:.0}, max {:.0} over {} pings",
            q(v, 0.5),
            q(v, 0.9),
            q(v, 0.99),
            q(v, 1.0),
            v.len()
        );
    }
    let p50 = q(&lat.relay, 0.5) - q(&lat.direct, 0.5);
    println!(
        "relay's added latency per hop{tag} (us): p50 {p50:.0}, p90 {:.0}, p99 {:.0} (relay path minus direct path, quantile by quantile)",
        q(&lat.relay, 0.9) - q(&lat.direct, 0.9),
        q(&lat.relay, 0.99) - q(&lat.direct, 0.99)
    );
    p50
}

pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

/// One-way latencies, microseconds: through a relay in passthrough mode
/// (this process publishes a trigger packet of the leader on one DDS
/// participant, the relay, its own process, forwards it at once to
/// follower 1's packets_in, which this process reads on a second
/// participant) and, as the baseline, direct (the same packet from the
/// first participant to the second, no relay). Pings alternate between
/// the two paths, so both see the same machine.
pub struct Latency {
    pub relay: Vec<f64>,
    pub direct: Vec<f64>,
}

/// Reads `stream` until the message of step `k` (at most 5 s).
async fn until_step<M, I, E, S>(
    stream: &mut S,
    k: u64,
    step: impl Fn(&M) -> u64,
    path: &str,
) -> Result<(), String>
where
    S: futures::Stream<Item = Result<(M, I), E>> + Unpin,
{
    use futures::StreamExt;
    loop {
        match tokio::time::timeout(std::time::Duration::from_secs(5), stream.next()).await {
            Ok(Some(Ok((m, _)))) if step(&m) == k => return Ok(()),
            Ok(_) => continue,
            Err(_) => return Err(format!("{path} ping {k} lost")),
        }
    }
}

/// A keystore of `--scenario` with the bench's enclaves, in a temporary
/// directory (valid one day).
fn bench_keystore(a: &DdsBenchArgs) -> Result<std::path::PathBuf, String> {
    use crate::keystore::{members, write_keystore, Member};
    let file = ftc_params::rosparams::ParamFile::load(&a.scenario).map_err(|e| e.to_string())?;
    let sc =
        ftc_params::Scenario::from_file(&file, &Default::default()).map_err(|e| e.to_string())?;
    let n = sc.dims.followers;
    let mut ms = members(n, &[]);
    ms.extend([Member::BenchSender, Member::BenchReceiver]);
    let ks = std::env::temp_dir().join(format!("ftc-bench-dds-ks-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&ks);
    write_keystore(&ks, &ms, n, 1)?;
    Ok(ks)
}

/// The relay node (`netsim_node`, beside this binary) in passthrough
/// mode, in `domain`, with its enclave's keys when `sec`.
fn spawn_relay(
    a: &DdsBenchArgs,
    domain: u16,
    sec: Option<&std::path::Path>,
) -> Result<std::process::Child, String> {
    let bins = std::env::current_exe().map_err(|e| e.to_string())?;
    let relay_bin = bins.parent().ok_or("no bin dir")?.join("netsim_node");
    std::process::Command::new(&relay_bin)
        .args(["--ros-args", "--params-file"])
        .arg(&a.scenario)
        .args(["-p", "passthrough:=true"])
        .env("ROS_DOMAIN_ID", domain.to_string())
        .envs(
            sec.map(|ks| ftc_rosnode::security::env_for(ks, ftc_rosnode::topics::NETSIM))
                .into_iter()
                .flatten(),
        )
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .map_err(|e| format!("cannot start {}: {e}", relay_bin.display()))
}

/// `sec`: a keystore with the bench's enclaves (DDS Security on the relay
/// and both participants), or None.
fn relay_latency(
    a: &DdsBenchArgs,
    domain: u16,
    sec: Option<&std::path::Path>,
) -> Result<Latency, String> {
    use crate::keystore::{BENCH_DIRECT, BENCH_RECEIVER, BENCH_SENDER};
    use ftc_msgs::ftc_msgs::{PacketDelivery, TriggerPacket};
    use ftc_rosnode::host::{create_publisher, create_subscription};
    use ftc_rosnode::topics::QosClass;
    use futures::StreamExt;
    let mut relay = spawn_relay(a, domain, sec)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| e.to_string())?;
    let result = rt.block_on(async {
        let node = |ctx: &ros2_client::Context, name: &str| {
            ctx.new_node(
                ros2_client::NodeName::new("/", name).map_err(|e| e.to_string())?,
                ftc_rosnode::host::suite_node_options(),
            )
            .map_err(|e| format!("{e:?}"))
        };
        // Plain: no ROS_SECURITY_* at all; secure: each its enclave.
        let ctx = |enclave: &str| {
            let vars = sec.map(|ks| ftc_rosnode::security::env_for(ks, enclave));
            ftc_rosnode::context_in(domain, &|k| {
                if k.starts_with("ROS_SECURITY_") {
                    vars.as_ref()?
                        .iter()
                        .find(|(n, _)| *n == k)
                        .map(|(_, v)| v.clone())
                } else {
                    std::env::var(k).ok()
                }
            })
        };
        let ctx_tx = ctx(BENCH_SENDER)?;
        let ctx_rx = ctx(BENCH_RECEIVER)?;
        let mut tx = node(&ctx_tx, BENCH_SENDER.trim_start_matches('/'))?;
        let mut rx = node(&ctx_rx, BENCH_RECEIVER.trim_start_matches('/'))?;
        let publ = create_publisher::<TriggerPacket>(&mut tx, "/leader/packet", QosClass::Step)?;
        let direct_pub =
            create_publisher::<TriggerPacket>(&mut tx, BENCH_DIRECT, QosClass::Step)?;
        let sub = create_subscription::<PacketDelivery>(
            &mut rx,
            "/follower_1/packets_in",
            QosClass::Deliveries,
        )?;
        let direct_sub =
            create_subscription::<TriggerPacket>(&mut rx, BENCH_DIRECT, QosClass::Step)?;
        for n in [&mut tx, &mut rx] {
            let spinner = n.spinner().map_err(|e| format!("{e:?}"))?;
            tokio::spawn(async move {
                let _ = spinner.spin().await;
            });
        }
        let stream = sub.async_stream();
        futures::pin_mut!(stream);
        let direct_stream = direct_sub.async_stream();
        futures::pin_mut!(direct_stream);
        let packet = |k: u64| TriggerPacket {
            agent: 0,
            stamp_step: k,
            x_hat: vec![0.0; 2],
            f_a_hat: vec![0.0],
            u: vec![0.0],
            ..Default::default()
        };
        // Warm up until both paths work (discovery).
        let deadline = Instant::now() + std::time::Duration::from_secs(30);
        let mut k = 0u64;
        let (mut relay_up, mut direct_up) = (false, false);
        while !(relay_up && direct_up) {
            if Instant::now() > deadline {
                return Err(format!(
                    "no answer within 30 s (relay path {relay_up}, direct path {direct_up})"
                ));
            }
            k += 1;
            let _ = publ.publish(packet(k));
            let _ = direct_pub.publish(packet(k));
            let until = tokio::time::sleep(std::time::Duration::from_millis(200));
            tokio::pin!(until);
            loop {
                tokio::select! {
                    Some(Ok((m, _))) = stream.next() => if m.step == k { relay_up = true; },
                    Some(Ok((m, _))) = direct_stream.next() => if m.stamp_step == k { direct_up = true; },
                    _ = &mut until => break,
                }
                if relay_up && direct_up {
                    break;
                }
            }
        }
        let mut lat = Latency {
            relay: Vec::with_capacity(a.pings),
            direct: Vec::with_capacity(a.pings),
        };
        for _ in 0..a.pings {
            k += 1;
            let t = Instant::now();
            publ.publish(packet(k)).map_err(|e| format!("{e:?}"))?;
            until_step(&mut stream, k, |m| m.step, "relay").await?;
            lat.relay.push(t.elapsed().as_secs_f64() * 1e6);
            let t = Instant::now();
            direct_pub.publish(packet(k)).map_err(|e| format!("{e:?}"))?;
            until_step(&mut direct_stream, k, |m| m.stamp_step, "direct").await?;
            lat.direct.push(t.elapsed().as_secs_f64() * 1e6);
        }
        Ok(lat)
    });
    let _ = relay.kill();
    let _ = relay.wait();
    result
}
