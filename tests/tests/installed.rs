//! `ftc` installed alone (`cargo install --path launcher`: no node binary
//! beside it) still launches the graph, from any directory: each node runs
//! as `ftc host --node BINARY ...`. The run equals `ftc sim`.

use std::process::Command;

use ftc_tests::{assert_launched, assert_same_run, binary, domain, repo, sim, temp_dir};

#[test]
fn ftc_alone_in_a_directory_launches_the_graph_from_anywhere() {
    let t = temp_dir("installed");
    let bin = t.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    std::fs::copy(binary("ftc"), bin.join("ftc")).unwrap();
    let elsewhere = t.join("elsewhere");
    std::fs::create_dir_all(&elsewhere).unwrap();
    let scenario = repo().join("params/paper_tuned.yaml");
    let d = domain();
    let o = Command::new(bin.join("ftc"))
        .arg("launch")
        .arg(&scenario)
        .args(["--mode", "lockstep", "--steps", "100", "-q", "--out", "run"])
        .current_dir(&elsewhere)
        .env("ROS_DOMAIN_ID", d.id.to_string())
        .output()
        .unwrap();
    assert_launched(&o);
    let logs = std::fs::read_to_string(elsewhere.join("run/logs/netsim.log")).unwrap_or_default();
    assert!(
        std::fs::read_dir(&bin).unwrap().count() == 1,
        "only ftc in its directory"
    );
    sim(
        scenario.to_str().unwrap(),
        &t.join("sim"),
        &["--steps", "100"],
    );
    assert_same_run(&t.join("sim"), &elsewhere.join("run"));
    assert!(!logs.contains("error"), "{logs}");
}
