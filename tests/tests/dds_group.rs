//! How `ftc launch` groups nodes into processes (issue 11): `--group node`
//! (one process per node), `--group agent` (one process per agent: its
//! agent, observer and controller on one DDS participant) and
//! `--container` (every node in the launcher's process) run the same graph:
//! the same nodes as ROS 2 sees them, and in lockstep the same run as
//! `ftc sim`, byte for byte. With `--group agent` a killed agent process
//! comes back with its three nodes, which resume exactly.

use std::time::{Duration, Instant};

use ftc_tests::{
    assert_launched, assert_same_run, binary, domain, json, kill9, launch, launch_cmd, repo, sim,
    spawn_launch, status_when_closed, temp_dir,
};

/// The three groupings, as `ftc launch` arguments.
const GROUPINGS: [(&str, &[&str]); 3] = [
    ("node", &["--group", "node"]),
    ("agent", &["--group", "agent"]),
    ("container", &["--container"]),
];

#[test]
fn lockstep_is_sim_byte_for_byte_in_every_grouping() {
    let t = temp_dir("group-lockstep");
    let steps = ["--steps", "200"];
    sim("paper_tuned", &t.join("sim"), &steps);
    for (name, args) in GROUPINGS {
        let mut all = vec!["--mode", "lockstep"];
        all.extend(args);
        all.extend(steps);
        let o = launch("paper_tuned", &t.join(name), &all);
        assert_launched(&o);
        assert_same_run(&t.join("sim"), &t.join(name));
        let l = json(&t.join(name).join("launch.json"));
        assert_eq!(l["group"], name, "{l}");
    }
    // 15 nodes and the recorder: 16 processes, or one per agent (5), the
    // relay and the recorder; the container's are the launcher's own.
    let procs = |g: &str| json(&t.join(g).join("launch.json"))["processes"].clone();
    assert_eq!(procs("node"), 16);
    assert_eq!(procs("agent"), 7);
    assert_eq!(procs("container"), 0);
}

/// Scenarios no shipped file has (issue 11 item 4; the brief's "unseen
/// cases"): `ftc scenario` draws a topology family, a size, a pinning, a
/// seed of the initial states and faults from `FTC_TEST_SEED` (a fixed
/// default, so that CI is reproducible; set it to draw others), and in
/// lockstep every grouping is still `ftc sim` of the same file byte for
/// byte.
#[test]
fn generated_scenarios_are_sim_byte_for_byte_in_every_grouping() {
    let seed: u64 = std::env::var("FTC_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_261_216);
    let mut rng = ftc_params::rng::Rng::new(seed);
    let mut draw = |n: u64| rng.next_u64() % n;
    const PINNING: [&str; 3] = ["first:1", "every:2", "all"];
    let t = temp_dir("group-generated");
    let base = repo().join("params/paper_tuned.yaml");
    let mut case = 0;
    let mut draws = 0;
    while case < 2 {
        draws += 1;
        assert!(draws <= 20, "FTC_TEST_SEED={seed}: 20 draws, {case} usable");
        let family = ftc_params::TOPOLOGY_FAMILIES
            [draw(ftc_params::TOPOLOGY_FAMILIES.len() as u64) as usize];
        let n = (3 + draw(4)).to_string();
        let pinning = PINNING[draw(3) as usize];
        let s = draw(1_000_000).to_string();
        let faults = (1 + draw(4)).to_string();
        let what = format!(
            "FTC_TEST_SEED={seed}, draw {draws}: -t {family} -N {n} --pinning {pinning} --seed {s} --faults {faults}"
        );
        let dir = t.join(format!("draw{draws}"));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("scenario.yaml");
        let o = std::process::Command::new(binary("ftc"))
            .arg("scenario")
            .arg(&base)
            .args(["-t", family, "-N", &n, "--pinning", pinning])
            .args(["--seed", &s, "--faults", &faults, "--steps", "150"])
            .arg("--fix-coupling")
            .arg("-o")
            .arg(&file)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        if o.status.code() == Some(2) && err.contains("no coupling c works for this graph") {
            // The base's K has no coupling for this graph (a dense one with
            // few pinned followers): refused with the reason, no file.
            assert!(
                !file.exists(),
                "{what}: refused, but wrote {}",
                file.display()
            );
            eprintln!("{what}: refused (no coupling c works), drawing again");
            continue;
        }
        assert!(o.status.success(), "ftc scenario ({what}): {err}");
        case += 1;
        let file = file.to_str().unwrap();
        sim(file, &dir.join("sim"), &[]);
        for (name, args) in GROUPINGS {
            let mut all = vec!["--mode", "lockstep"];
            all.extend(args);
            let o = launch(file, &dir.join(name), &all);
            assert!(
                o.status.success(),
                "{what}, {name}: launch failed: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            assert_same_run(&dir.join("sim"), &dir.join(name));
        }
        eprintln!("{what}: sim = lockstep in every grouping");
    }
}

/// Past the 120 well-known participant ids of a domain on one host (RustDDS
/// patch 22, third_party/README.md): with every one of them taken (here by
/// plain sockets on the SPDP ports of the test's domain, as 120 other
/// participants would), each process of the graph takes ephemeral ports,
/// the participants find each other and the run is `ftc sim` byte for byte.
/// Before the patch each process failed with "Could not find free
/// ParticipantId".
#[test]
fn a_graph_past_the_well_known_participant_ids_runs_on_ephemeral_ports() {
    let t = temp_dir("group-ephemeral");
    let d = domain();
    let held: Vec<std::net::UdpSocket> = (0..120u16)
        .filter_map(|pid| std::net::UdpSocket::bind(("0.0.0.0", 7410 + 250 * d.id + 2 * pid)).ok())
        .collect();
    assert_eq!(
        held.len(),
        120,
        "some SPDP port of domain {} is in use already",
        d.id
    );
    let steps = ["--steps", "100"];
    sim("paper", &t.join("sim"), &steps);
    let o = launch_cmd(
        &d,
        "paper",
        &["--group", "agent", "--mode", "lockstep", "-q"],
    )
    .args(steps)
    .arg("--out")
    .arg(t.join("dds"))
    .output()
    .unwrap();
    assert_launched(&o);
    assert_same_run(&t.join("sim"), &t.join("dds"));
    drop(held);
}

/// `--container --threads 2`: the agents' nodes on two worker threads
/// (each agent's three together), the relay and the collector on the
/// launcher's: in lockstep still `ftc sim` byte for byte (with the
/// recorder), and in realtime a run with every row.
#[test]
fn the_container_on_worker_threads_runs_the_same_graph() {
    let t = temp_dir("group-threads");
    let steps = ["--steps", "200"];
    sim("paper_tuned", &t.join("sim"), &steps);
    let mut all = vec!["--mode", "lockstep", "--container", "--threads", "2"];
    all.extend(steps);
    let o = launch("paper_tuned", &t.join("lockstep"), &all);
    assert_launched(&o);
    assert_same_run(&t.join("sim"), &t.join("lockstep"));
    let l = json(&t.join("lockstep").join("launch.json"));
    assert_eq!(l["threads"], 2, "{l}");
    assert_eq!(l["group"], "container", "{l}");
    assert!(t.join("lockstep").join("bag").is_dir());
    let rt = [
        "--mode",
        "realtime",
        "--period-ms",
        "10",
        "--steps",
        "300",
        "--container",
        "--threads",
        "2",
        "--no-record",
    ];
    let o = launch("paper_tuned", &t.join("realtime"), &rt);
    assert_launched(&o);
    let l = json(&t.join("realtime").join("launch.json"));
    assert_eq!(l["threads"], 2, "{l}");
    let rows = std::fs::read_to_string(t.join("realtime").join("trajectory.csv")).unwrap();
    // A header, then a row per agent and step (5 agents).
    assert_eq!(rows.lines().count(), 1 + 5 * 300);
}

/// The full names of the graph's nodes (`ftc launch --dry-run`) and the
/// launcher's own.
fn graph_fqns() -> Vec<String> {
    let d = domain();
    let mut names = ftc_tests::dry_run_fqns(&d, "paper", &["--mode", "realtime"]);
    names.push("/ftc_launch".into());
    names.sort();
    names
}

/// What rclpy's graph API (`ros2 node list`) shows during a realtime run,
/// in each grouping: the same nodes, with the same names and namespaces.
#[test]
fn ros2_sees_the_same_nodes_in_every_grouping() {
    let expect = graph_fqns();
    let t = temp_dir("group-names");
    let mut seen = Vec::new();
    for (name, args) in GROUPINGS {
        let d = domain();
        let status = t.join(format!("{name}.status.json"));
        let mut all = vec!["--mode", "realtime", "--steps", "3000", "-q", "--no-record"];
        all.extend(args);
        let mut run = launch_cmd(&d, "paper", &all)
            .arg("--status-file")
            .arg(&status)
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(t.join(format!("{name}.stderr"))).unwrap())
            .spawn()
            .unwrap();
        // Once every node is READY.
        let what = format!("{name}: the graph did not come up");
        ftc_tests::status_until(&status, &what, 50, |s| {
            s["ready"] == s["nodes"] && s["nodes"].as_u64() > Some(0)
        });
        let names = ftc_tests::rclpy_sees(&d, &expect, &mut run, &format!("{name}: "));
        assert_eq!(names, expect, "{name}: the nodes rclpy sees");
        seen.push(names);
    }
    assert!(seen.windows(2).all(|w| w[0] == w[1]));
}

/// `--group agent --respawn`: killing the process of follower 3 (its
/// agent, observer and controller) brings back all three; each resumes
/// exactly, so the run is still `ftc sim`'s byte for byte.
#[test]
fn a_killed_agent_process_brings_back_its_three_nodes_exactly() {
    let t = temp_dir("group-respawn");
    let steps = "400";
    sim("paper", &t.join("sim"), &["--steps", steps]);
    let d = domain();
    let status = t.join("status.json");
    let out = t.join("dds");
    let run = spawn_launch(
        &d,
        "paper",
        &[
            "--mode",
            "lockstep",
            "--group",
            "agent",
            "--respawn",
            "-q",
            "--steps",
            steps,
        ],
        &out,
        &status,
    );
    let st = status_when_closed(&status, 150);
    let nodes = [
        "/follower_3/agent",
        "/follower_3/observer",
        "/follower_3/controller",
    ];
    let pid = st["pids"][nodes[0]].as_u64().unwrap();
    for n in nodes {
        assert_eq!(st["pids"][n].as_u64(), Some(pid), "one process: {st}");
    }
    assert_ne!(st["pids"]["/follower_2/agent"].as_u64(), Some(pid));
    kill9(pid);
    let o = run.wait_with_output().unwrap();
    assert_launched(&o);
    let l = json(&out.join("launch.json"));
    for n in nodes {
        assert_eq!(l["restarts"][n], 1, "{n}: {l}");
    }
    assert_eq!(l["restarts"].as_object().unwrap().len(), 3, "{l}");
    assert_same_run(&t.join("sim"), &out);
}

/// The same in realtime: follower 1's process killed mid-run comes back
/// with its three nodes (on the run's step 0, which the launcher hands
/// them), and every row of every step is in the trajectory.
#[test]
fn realtime_a_killed_agent_process_comes_back_and_the_run_completes() {
    let t = temp_dir("group-respawn-rt");
    let d = domain();
    let status = t.join("status.json");
    let out = t.join("run");
    let steps = 800u64;
    let steps_arg = steps.to_string();
    let mut args = ftc_tests::realtime_respawn(&steps_arg).to_vec();
    args.extend(["--group", "agent"]);
    let run = spawn_launch(&d, "paper_tuned", &args, &out, &status);
    // Kill once the realtime steps are under way (status "step" >= 250).
    let deadline = Instant::now() + Duration::from_secs(90);
    let pid = loop {
        assert!(Instant::now() < deadline, "the run did not reach step 250");
        let s = std::fs::read_to_string(&status)
            .ok()
            .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok());
        if let Some(s) = s {
            if s["step"].as_u64().is_some_and(|k| k >= 250) {
                break s["pids"]["/follower_1/observer"].as_u64().unwrap();
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    kill9(pid);
    let o = run.wait_with_output().unwrap();
    assert_launched(&o);
    let l = json(&out.join("launch.json"));
    for n in [
        "/follower_1/agent",
        "/follower_1/observer",
        "/follower_1/controller",
    ] {
        assert_eq!(l["restarts"][n], 1, "{n}: {l}");
    }
    let csv = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    assert_eq!(csv.lines().count() as u64, 1 + 5 * steps);
    // The process's log (both lives): its agent took step 0 from the
    // relay's /ftc/start_time; restarted, it was given the same time.
    let log = std::fs::read_to_string(out.join("logs/follower_1.log")).unwrap();
    let t0 = l["start_time_ns"].as_u64().unwrap();
    assert!(
        log.contains(&format!("[/follower_1/agent] step 0 at {t0} ns")),
        "{log}"
    );
}
