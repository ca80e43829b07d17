//! The live view (`ftc launch --live`, node `/foxglove`) seen by Foxglove's
//! own client (tests/node/live_client.mjs: @foxglove/ws-protocol,
//! @foxglove/rosmsg, @foxglove/rosmsg2-serialization, installed by
//! scripts/node-deps.sh): one lockstep run with a client that reads and
//! decodes everything, one that stops reading, three that send garbage and
//! one that connects mid-run.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use ftc_tests::{
    assert_launched, assert_same_run, binary, domain, json, launch_cmd, repo, sim, temp_dir,
};

/// The directory scripts/node-deps.sh installs into, with the client copied in
/// (its imports resolve from where it is). Fails, not skips, without it.
fn node_dir() -> PathBuf {
    let dir = std::env::var("FTC_NODE_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|_| repo().join("build/node"));
    assert!(
        dir.join("node_modules/@foxglove/ws-protocol").exists(),
        "{} has no @foxglove/ws-protocol: run scripts/node-deps.sh first (scripts/test.sh does)",
        dir.display()
    );
    std::fs::copy(
        repo().join("tests/node/live_client.mjs"),
        dir.join("live_client.mjs"),
    )
    .expect("copy the client");
    dir
}

fn node(dir: &Path, args: &[&str]) -> Command {
    let mut c = Command::new("node");
    c.arg(dir.join("live_client.mjs"))
        .args(args)
        .current_dir(dir);
    c
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A live test's set-up: the clients' directory, a domain and a free
/// address for the server.
fn live_setup() -> (PathBuf, ftc_tests::Domain, String) {
    let nd = node_dir();
    let d = domain();
    let addr = format!("127.0.0.1:{}", free_port());
    (nd, d, addr)
}

const STEPS: u64 = 3000;

/// The full decoding client must keep up with a lockstep run (its queue
/// holds 16384 frames; what does not fit is dropped, by design): that
/// test runs alone (write), the other graphs of this file beside each
/// other (read), so that 2 cores are not shared by four graphs and five
/// Node.js clients while it decodes.
static GRAPHS: ftc_tests::Graphs = ftc_tests::Graphs::new();

#[test]
fn foxglove_clients_decode_the_run_and_neither_a_stalled_nor_a_garbage_client_changes_it() {
    let _alone = GRAPHS.alone();
    let t = temp_dir("live");
    let (nd, d, addr) = live_setup();
    let steps = STEPS.to_string();
    let extra = ["--steps", steps.as_str()];
    // Step 0 waits for the full and the stalled client (both read every channel).
    let launch = launch_cmd(&d, "paper_tuned", &["--mode", "lockstep", "-q"])
        .args(extra)
        .args(["--live", &addr, "--live-wait-clients", "2", "--out"])
        .arg(t.join("dds"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let out = t.join("client.json");
    let client = node(
        &nd,
        &[
            "run",
            &format!("ws://{addr}"),
            out.to_str().unwrap(),
            "--late-step",
            "1000",
        ],
    )
    .output()
    .expect("run node (scripts/node-deps.sh installs it)");
    let launched = launch.wait_with_output().unwrap();
    assert_launched(&launched);
    assert!(
        client.status.success(),
        "client: {}",
        String::from_utf8_lossy(&client.stderr)
    );
    let c = json(&out);

    // Every suite topic and the derived ones advertised, CDR ones with their ros2msg schema.
    let agents = 5;
    let mut want: Vec<String> = recorder_node::node::suite_topics(agents);
    want.extend(
        live_node::derived::Derived::channels(agents)
            .iter()
            .map(|d| d.topic.to_string()),
    );
    let chans = c["channels"].as_object().unwrap();
    for topic in &want {
        let ch = &chans
            .get(topic)
            .unwrap_or_else(|| panic!("{topic} not advertised"));
        let derived = topic.starts_with("/ftc/live/");
        let (enc, schema) = if derived {
            ("json", "jsonschema")
        } else {
            ("cdr", "ros2msg")
        };
        assert_eq!(ch["encoding"], enc, "{topic}");
        assert_eq!(ch["schemaEncoding"], schema, "{topic}");
    }
    assert_eq!(chans.len(), want.len());
    assert_eq!(
        c["undecodable"],
        serde_json::json!([]),
        "every message decodes"
    );
    for i in 0..agents {
        let ns = ftc_params::agent_namespace(i);
        for t in ["state", "output", "estimate", "trigger"] {
            assert_eq!(c["messages"][format!("{ns}/{t}")], STEPS, "{ns}/{t}");
        }
    }
    for t in ["tracking_error", "fault_error", "trigger"] {
        assert_eq!(c["messages"][format!("/ftc/live/{t}")], STEPS, "{t}");
    }
    assert!(c["messages"]["/ftc/live/delays"].as_u64().unwrap() > 0);
    // Both kinds of link: a sensor packet's delay and a control sequence's age.
    let delays = c["derived"]["/ftc/live/delays"].as_array().unwrap();
    for key in ["link_0_1", "actuator_1"] {
        let seen: Vec<u64> = delays.iter().filter_map(|d| d[key].as_u64()).collect();
        assert!(!seen.is_empty(), "no {key} in /ftc/live/delays");
        assert!(seen.iter().all(|&d| d <= 8), "{key}: {seen:?}");
    }
    // The derived channels: one message per step, in order.
    for (i, te) in c["derived"]["/ftc/live/tracking_error"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
    {
        assert_eq!(te["step"], i as u64);
        assert!(te["follower_4"].as_f64().unwrap() >= 0.0);
    }
    assert_eq!(
        c["serverInfo"]["capabilities"],
        serde_json::json!(["parameters"])
    );
    // The graph's parameters, through getParameters.
    let p = &c["parameters"];
    assert_eq!(p["id"], "all", "{p}");
    assert_eq!(p["values"]["steps"], STEPS, "{p}");
    assert_eq!(p["values"]["trigger.law"], "predictive", "{p}");

    // The decoded states, outputs, estimates and triggers equal trajectory.csv.
    let cmp = node(
        &nd,
        &[
            "compare",
            out.to_str().unwrap(),
            t.join("dds/trajectory.csv").to_str().unwrap(),
        ],
    )
    .output()
    .unwrap();
    assert!(
        cmp.status.success(),
        "decoded messages differ from trajectory.csv: {}",
        String::from_utf8_lossy(&cmp.stdout)
    );

    // A client connecting mid-run gets every channel advertised.
    let late = &c["late"];
    let late_topics: Vec<&str> = late["topics"]
        .as_array()
        .expect("the late client ran")
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    assert_eq!(late_topics.len(), want.len());
    assert!(want.iter().all(|w| late_topics.contains(&w.as_str())));
    let at = late["stepWhenAdvertised"].as_u64().unwrap();
    assert!(
        (1000..STEPS - 1).contains(&at),
        "advertised at step {at}: not mid-run"
    );

    // Garbage: each of the three is disconnected, with a status saying why where it can read one.
    let g = c["garbage"].as_array().unwrap();
    assert_eq!(g.len(), 3);
    for x in &g[..2] {
        assert_eq!(x["closeCode"], 1002, "{x}");
        assert_eq!(x["lastStatus"]["level"], 2, "{x}");
    }
    assert_eq!(g[2]["upgraded"], true, "{}", g[2]);
    let l = json(&t.join("dds/launch.json"));
    let fox = &l["node_counters"]["/foxglove"];
    assert_eq!(fox["rejected:client_garbage"], 3, "{fox}");
    // The stalled client lost frames (its queue was full), and nothing else did.
    assert!(fox["client_frames_dropped"].as_u64().unwrap() > 0, "{fox}");
    assert_eq!(c["stalled"]["subscribed"], want.len());

    // The run is the in-memory simulation's, byte for byte.
    sim("paper_tuned", &t.join("sim"), &extra);
    assert_same_run(&t.join("sim"), &t.join("dds"));
}

#[test]
fn the_live_view_runs_on_its_own_beside_a_graph() {
    let _g = GRAPHS.beside_others();
    let (nd, d, addr) = live_setup();
    let scenario = repo().join("params/paper_tuned.yaml");
    // `live_node` started by hand, READY once one client reads every channel.
    let mut live = Command::new(binary("live_node"))
        .arg("--ros-args")
        .arg("--params-file")
        .arg(&scenario)
        .args(["-p", &format!("live_address:={addr}")])
        .args(["-p", "live_wait_clients:=1"])
        .env("ROS_DOMAIN_ID", d.id.to_string())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let client = node(&nd, &["read", &format!("ws://{addr}")])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The graph waits for it as for any node of its own (`--expect-node`).
    let o = launch_cmd(
        &d,
        "paper_tuned",
        &[
            "--mode",
            "lockstep",
            "--steps",
            "300",
            "-q",
            "--expect-node",
            "/foxglove",
        ],
    )
    .output()
    .unwrap();
    assert_launched(&o);
    assert!(Command::new("kill")
        .args(["-INT", &live.id().to_string()])
        .status()
        .unwrap()
        .success());
    let st = live.wait().unwrap();
    let c = client.wait_with_output().unwrap();
    assert!(st.success(), "live_node: {st:?}");
    assert!(c.status.success(), "{}", String::from_utf8_lossy(&c.stderr));
    let v: serde_json::Value = serde_json::from_slice(&c.stdout).expect("the client's JSON");
    assert_eq!(v["undecodable"], serde_json::json!([]));
    for i in 0..5 {
        let ns = ftc_params::agent_namespace(i);
        for t in ["state", "output", "estimate", "trigger"] {
            assert_eq!(v["messages"][format!("{ns}/{t}")], 300, "{ns}/{t}: {v}");
        }
    }
    assert_eq!(v["messages"]["/ftc/live/tracking_error"], 300, "{v}");
}

/// The live view's counter `key` in a run's launch.json (0 if never counted).
fn fox_counter(run: &Path, key: &str) -> u64 {
    json(&run.join("launch.json"))["node_counters"]["/foxglove"][key]
        .as_u64()
        .unwrap_or(0)
}

#[test]
fn without_a_recorder_the_live_view_reads_a_topic_only_while_a_client_reads_its_channel() {
    let _g = GRAPHS.beside_others();
    let t = temp_dir("live-lazy");
    let (nd, d, addr) = live_setup();
    let args = [
        "--mode",
        "lockstep",
        "-q",
        "--no-record",
        "--live",
        addr.as_str(),
    ];
    let launch = |steps: &str, out: &str| {
        let o = launch_cmd(&d, "paper_tuned", &args)
            .args(["--steps", steps, "--out"])
            .arg(t.join(out))
            .output()
            .unwrap();
        assert_launched(&o);
    };
    // No client: every channel advertised, no reader of any topic.
    launch("300", "alone");
    assert_eq!(fox_counter(&t.join("alone"), "topic_readers_opened"), 0);
    assert_eq!(fox_counter(&t.join("alone"), "messages_in"), 0);

    // A client (connecting as soon as the server is up, step 0 not waiting
    // for it) subscribes to every channel: a reader per suite topic, and
    // the messages flow.
    let client = node(&nd, &["read", &format!("ws://{addr}")])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    launch("3000", "client");
    let c = client.wait_with_output().unwrap();
    assert!(c.status.success(), "{}", String::from_utf8_lossy(&c.stderr));
    let v: serde_json::Value = serde_json::from_slice(&c.stdout).expect("the client's JSON");
    assert_eq!(v["undecodable"], serde_json::json!([]));
    assert!(
        v["messages"]["/leader/state"].as_u64().unwrap_or(0) > 0,
        "{v}"
    );
    assert!(
        v["messages"]["/ftc/live/tracking_error"]
            .as_u64()
            .unwrap_or(0)
            > 0,
        "{v}"
    );
    let topics = recorder_node::node::suite_topics(5).len() as u64;
    let run = t.join("client");
    assert_eq!(fox_counter(&run, "topic_readers_opened"), topics);
    assert_eq!(fox_counter(&run, "topic_readers_max"), topics);
    assert!(fox_counter(&run, "messages_in") > 0);
}

/// With the recorder, `/foxglove` runs in the recorder's process, fed by
/// its readers: still its own ROS node, as `ros2 node list` (rclpy's graph
/// API) shows it beside `/recorder` and every node of the graph.
#[test]
fn beside_the_recorder_the_live_view_is_its_own_node_in_the_recorders_process() {
    let _g = GRAPHS.beside_others();
    let t = temp_dir("live-hosted");
    let d = domain();
    let addr = format!("127.0.0.1:{}", free_port());
    let mut expect = ftc_tests::dry_run_fqns(&d, "paper", &["--mode", "realtime", "--live"]);
    assert!(expect.iter().any(|n| n == "/foxglove"));
    expect.extend(["/recorder".to_string(), "/ftc_launch".to_string()]);
    expect.sort();
    let status = t.join("status.json");
    let run_dir = t.join("run");
    let mut run = launch_cmd(
        &d,
        "paper",
        // Long enough not to end before rclpy looks (stopped below).
        &[
            "--mode", "realtime", "--steps", "30000", "-q", "--live", &addr,
        ],
    )
    .arg("--out")
    .arg(&run_dir)
    .arg("--status-file")
    .arg(&status)
    .stdout(Stdio::null())
    .stderr(Stdio::null())
    .spawn()
    .unwrap();
    ftc_tests::wait_until_up(&status, |s| {
        s["ready"] == s["nodes"] && s["nodes"].as_u64() > Some(0)
    });
    let names = ftc_tests::rclpy_sees(&d, &expect, &mut run, "");
    assert_eq!(names, expect);
    // One process for both, whose log says where the live view reads from.
    let logs = run_dir.join("logs");
    assert!(!logs.join("foxglove.log").exists());
    let log = std::fs::read_to_string(logs.join("recorder.log")).unwrap();
    assert!(
        log.contains("messages from the recorder of this process"),
        "{log}"
    );
}

#[test]
fn a_live_address_in_use_fails_the_launch_before_anything_starts() {
    let t = temp_dir("live-in-use");
    let d = domain();
    // Another server holds the port (a foxglove_bridge, a second launch).
    let held = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = held.local_addr().unwrap().to_string();
    let run_dir = t.join("run");
    let err = ftc_tests::exit_stderr(
        launch_cmd(&d, "paper", &["--steps", "50", "-q", "--live", &addr])
            .arg("--out")
            .arg(&run_dir),
        1,
    );
    assert!(
        err.contains(&format!("--live {addr}: cannot listen")) && err.contains("nothing started"),
        "{err}"
    );
    // Nothing ran: no node log, no bag, no launch.json.
    let logs = ftc_tests::logs(&run_dir);
    assert!(logs.is_empty(), "{logs:?}");
    assert!(!run_dir.join("bag").exists());
    assert!(!run_dir.join("launch.json").exists());
    drop(held);
}

#[test]
fn the_shipped_foxglove_layout_reads_topics_the_live_view_advertises() {
    let _g = GRAPHS.beside_others();
    let (nd, d, addr) = live_setup();
    let layout = repo().join("docs/foxglove/ftc.json");
    // Step 0 waits for the client, which subscribes as Foxglove does with
    // the layout open: to the topics its panels read, and no other.
    let launch = launch_cmd(&d, "paper_tuned", &["--mode", "lockstep", "-q"])
        .args(["--steps", "300", "--no-record"])
        .args(["--live", &addr, "--live-wait-clients", "1"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let c = node(
        &nd,
        &["layout", &format!("ws://{addr}"), layout.to_str().unwrap()],
    )
    .output()
    .expect("run node (scripts/node-deps.sh installs it)");
    assert_launched(&launch.wait_with_output().unwrap());
    assert!(c.status.success(), "{}", String::from_utf8_lossy(&c.stderr));
    let v: serde_json::Value = serde_json::from_slice(&c.stdout).expect("the client's JSON");
    assert_eq!(v["undecodable"], serde_json::json!([]), "{v}");
    let topics: Vec<&str> = v["layoutTopics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    // Every panel's topic is a channel of the live view: the layout's
    // topics are exactly the ones the client found advertised.
    assert_eq!(v["subscribed"], v["layoutTopics"], "{v}");
    for want in [
        "/follower_1/state",
        "/follower_1/estimate",
        "/ftc/live/tracking_error",
        "/ftc/live/fault_error",
        "/ftc/live/trigger",
        "/ftc/live/delays",
    ] {
        assert!(topics.contains(&want), "the layout reads {want}: {v}");
    }
    // A message per step on the per-step channels; the client read
    // nothing it did not subscribe to.
    for t in [
        "/follower_1/state",
        "/follower_1/estimate",
        "/ftc/live/tracking_error",
    ] {
        assert_eq!(v["messages"][t], 300, "{t}: {v}");
    }
    for (t, _) in v["messages"].as_object().unwrap() {
        assert!(topics.contains(&t.as_str()), "{t} is not the layout's: {v}");
    }
}
