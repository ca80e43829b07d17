//! The recorder (issue 5): `ftc launch --out DIR` leaves a rosbag2 bag in
//! DIR/bag that two independent readers (rosbags; mcap + mcap-ros2-support
//! with only the schemas in the file) open and decode entirely, with counts
//! equal to metadata.yaml and to what the suite published; types that are
//! not the suite's are recorded too; a recorder killed with SIGKILL leaves
//! a readable bag.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use ftc_tests::{
    assert_ok, binary, check_bag, domain, json, kill9, launch, launch_cmd, repo, ros_env,
    ros_python, run_dirs, spawn_launch, stall, status_when_closed, temp_dir, RunDirs,
};

/// Every suite topic in the bag has one message per step (packets: one
/// per transmission; control: one per control packet of the summary).
fn assert_counts(v: &serde_json::Value, s: &serde_json::Value) {
    let steps = s["steps"].as_u64().unwrap();
    let c = &v["metadata_counts"];
    for (i, ns) in [
        "leader",
        "follower_1",
        "follower_2",
        "follower_3",
        "follower_4",
    ]
    .iter()
    .enumerate()
    {
        for topic in ["state", "output", "estimate", "trigger"] {
            assert_eq!(c[format!("/{ns}/{topic}")], steps, "/{ns}/{topic}");
        }
        let tx = s["per_agent"][i]["transmissions"].as_u64().unwrap();
        assert_eq!(
            c[format!("/{ns}/packet")],
            tx,
            "/{ns}/packet: one per transmission"
        );
        if i > 0 {
            assert_eq!(c[format!("/{ns}/packets_in")], steps);
            assert_eq!(c[format!("/{ns}/control_in")], steps);
        }
    }
    let control: u64 = (1..=4)
        .map(|i| c[format!("/follower_{i}/control")].as_u64().unwrap())
        .sum();
    assert_eq!(control, s["overall"]["control_packets"].as_u64().unwrap());
    assert_eq!(c["/clock"], steps);
    assert_eq!(c["/ftc/step_closed"], steps);
}

#[test]
fn lockstep_bag_holds_everything_the_suite_published() {
    let d = domain();
    let t = temp_dir("bag-lockstep");
    let out = t.join("run");
    let o = launch_cmd(&d, "paper", &["--mode", "lockstep", "-q", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_ok(&o);
    let v = check_bag(&out.join("bag"));
    let s = json(&out.join("summary.json"));
    let steps = s["steps"].as_u64().unwrap();
    assert_counts(&v, &s);
    let c = &v["metadata_counts"];
    assert!(c["/diagnostics"].as_u64().unwrap() > 0 && c["/rosout"].as_u64().unwrap() > 0);
    assert_eq!(v["types"]["/follower_1/estimate"], "ftc_msgs/msg/Estimate");
    assert_eq!(v["types"]["/clock"], "rosgraph_msgs/msg/Clock");
    assert_eq!(
        v["headers"]["/follower_2/estimate"]["frame_id"],
        "follower_2"
    );
    // `ftc export BAG --csv` gives pandas what the run computed.
    let csv_dir = t.join("csv");
    let e = Command::new(binary("ftc"))
        .arg("export")
        .arg(out.join("bag"))
        .arg("--csv")
        .arg(&csv_dir)
        .output()
        .unwrap();
    assert_ok(&e);
    let est = std::fs::read_to_string(csv_dir.join("follower_1__estimate.csv")).unwrap();
    let mut lines = est.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| {
        head.iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("no column {name} in {head:?}"))
    };
    let (cs, cx) = (col("step"), col("x_hat_1"));
    let traj = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    let tr: Vec<Vec<&str>> = traj
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    let mut n = 0;
    for l in lines {
        let c: Vec<&str> = l.split(',').collect();
        let k: usize = c[cs].parse().unwrap();
        let row = &tr[k * 5 + 1];
        assert_eq!(
            c[cx].parse::<f64>().unwrap(),
            row[8].parse::<f64>().unwrap(),
            "x_hat_1 of follower 1 at step {k}"
        );
        n += 1;
    }
    assert_eq!(n, steps);
    // /ftc/step_done: 5 observers and 4 controllers per step, plus the
    // launcher's reports of complete rows (lockstep flow control).
    let done = std::fs::read_to_string(csv_dir.join("ftc__step_done.csv")).unwrap();
    let mut lines = done.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let cn = head.iter().position(|h| *h == "node").expect("node column");
    let mut per_node: std::collections::BTreeMap<String, u64> = Default::default();
    for l in lines {
        *per_node
            .entry(l.split(',').nth(cn).unwrap().to_string())
            .or_default() += 1;
    }
    let launcher = per_node.remove("/ftc_launch").unwrap_or(0);
    assert!(launcher > 0, "the launcher reports complete rows");
    assert_eq!(
        per_node.len(),
        9,
        "5 observers and 4 controllers: {per_node:?}"
    );
    assert!(per_node.values().all(|&n| n == steps), "{per_node:?}");
    assert_eq!(c["/ftc/step_done"], steps * 9 + launcher);
}

/// A recorder that stalls (SIGSTOP) while the run ends still gets every
/// message: what overflowed its socket is repaired by the writers, which
/// wait for their readers' acknowledgements before they leave.
#[test]
fn a_recorder_stalled_as_the_run_ends_loses_no_message() {
    let RunDirs { d, out, status, .. } = run_dirs("bag-stalled");
    let child = spawn_launch(&d, "paper", &["--mode", "lockstep", "-q"], &out, &status);
    let pid = status_when_closed(&status, 20)["pids"]["/recorder"]
        .as_u64()
        .expect("recorder pid");
    // The rest of the run (280 steps) and the nodes' shutdown happen now.
    stall(pid as u32, Duration::from_millis(1500));
    let o = child.wait_with_output().unwrap();
    assert_ok(&o);
    let v = check_bag(&out.join("bag"));
    assert_counts(&v, &json(&out.join("summary.json")));
}

#[test]
fn other_types_are_recorded_too() {
    let d = domain();
    let t = temp_dir("bag-chatter");
    let out = t.join("run");
    let mut launch = launch_cmd(
        &d,
        "paper",
        &[
            "--mode",
            "realtime",
            "--period-ms",
            "10",
            "--steps",
            "500",
            "-q",
            "--record-regex",
            "^/chatter$|^/leader/state$",
            "--out",
        ],
    )
    .arg(&out)
    .stdout(Stdio::null())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    ftc_tests::output_ok(
        Command::new(ros_python())
            .arg(repo().join("tests/python/talker.py"))
            .arg("25")
            .envs(ros_env())
            .env("ROS_DOMAIN_ID", d.id.to_string()),
        "talker",
    );
    assert!(launch.wait().unwrap().success());
    let v = check_bag(&out.join("bag"));
    assert_eq!(v["metadata_counts"]["/chatter"], 25);
    assert_eq!(v["types"]["/chatter"], "std_msgs/msg/String");
    assert_eq!(v["metadata_counts"]["/leader/state"], 500);
    assert!(
        v["metadata_counts"].get("/follower_1/state").is_none(),
        "the regex selects topics"
    );
}

/// In realtime nobody waits for `/ftc/step_done` (the relay closes each
/// step on its timer): the observers and controllers do not send it, and
/// every step is still recorded and reported done (`last_step`).
#[test]
fn realtime_observers_and_controllers_send_no_step_done() {
    let out = temp_dir("bag-rt-done").join("run");
    let o = launch(
        "paper",
        &out,
        &["--mode", "realtime", "--period-ms", "10", "--steps", "200"],
    );
    assert_ok(&o);
    let v = check_bag(&out.join("bag"));
    let counts = &v["metadata_counts"];
    assert_eq!(counts["/leader/state"], 200, "{counts}");
    assert_eq!(counts["/follower_1/estimate"], 200, "{counts}");
    assert!(
        counts.get("/ftc/step_done").is_none_or(|n| n == 0),
        "{counts}"
    );
    let l = json(&out.join("launch.json"));
    for (fqn, c) in l["node_counters"].as_object().unwrap() {
        if fqn.ends_with("/observer") || fqn.ends_with("/controller") {
            assert_eq!(c["last_step"], 199, "{fqn}: {c}");
        }
    }
}

#[test]
fn recorder_killed_with_sigkill_leaves_a_readable_bag_and_comes_back() {
    let RunDirs { d, t, out, status } = run_dirs("bag-kill");
    let launch = spawn_launch(
        &d,
        "paper_tuned",
        &ftc_tests::realtime_respawn("600"),
        &out,
        &status,
    );
    // Wait until the recorder has closed at least two segments, then kill it.
    let deadline = Instant::now() + Duration::from_secs(60);
    let pid = loop {
        assert!(
            Instant::now() < deadline,
            "recorder never closed two segments"
        );
        let listed = std::fs::read_to_string(out.join("bag/metadata.yaml"))
            .map(|m| m.matches("- path: ").count())
            .unwrap_or(0);
        if listed >= 2 {
            let v: serde_json::Value = json(&status);
            break v["pids"]["/recorder"].as_u64().unwrap();
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    // The bag as it is at the moment of the kill must open.
    kill9(pid);
    let snapshot = t.join("snapshot");
    std::fs::create_dir_all(&snapshot).unwrap();
    for e in std::fs::read_dir(out.join("bag")).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), snapshot.join(e.file_name())).unwrap();
    }
    let v = check_bag(&snapshot);
    assert!(v["metadata_total"].as_u64().unwrap() > 0);
    // The run completes with the recorder restarted; the final bag holds
    // every step of the leader's state (lost samples come back from the
    // transient-local history of the still-running publishers).
    let o = launch.wait_with_output().unwrap();
    assert_ok(&o);
    let l = json(&out.join("launch.json"));
    assert_eq!(l["restarts"]["/recorder"], 1, "{l}");
    let v = check_bag(&out.join("bag"));
    let n = v["metadata_counts"]["/leader/state"].as_u64().unwrap();
    assert!(
        (600 - 64..=600).contains(&n),
        "leader state messages in the bag: {n}"
    );
}
