//! launch/ftc.launch.py starts the same graph as `ftc launch` (same nodes,
//! names, namespaces, parameters): both command lines parse to the same
//! node setups. The launch file runs against stand-ins for `launch` and
//! `launch_ros`, which are not on PyPI (tests/python/launch_file_check.py).

use std::process::Command;

use ftc_rosnode::setup::{NodeSetup, Role};
use ftc_tests::{assert_ok, binary, node_args, repo, ros_python};

fn role(binary: &str) -> Role {
    match binary {
        "agent_node" => Role::Agent,
        "observer_node" => Role::Observer,
        "controller_node" => Role::Controller,
        "netsim_node" => Role::Netsim,
        other => panic!("unknown node binary {other}"),
    }
}

fn graph_of(v: &serde_json::Value) -> Vec<(String, String, Vec<String>)> {
    let mut g: Vec<(String, String, Vec<String>)> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|n| {
            (
                n["fqn"].as_str().unwrap().to_string(),
                n["binary"].as_str().unwrap().to_string(),
                node_args(n),
            )
        })
        .collect();
    g.sort();
    g
}

#[test]
fn launch_file_and_ftc_launch_start_the_same_graph() {
    for (scenario, mode) in [("paper", "lockstep"), ("general", "realtime")] {
        let path = repo().join("params").join(format!("{scenario}.yaml"));
        let rust = Command::new(binary("ftc"))
            .arg("launch")
            .arg(&path)
            .args(["--mode", mode, "--period-ms", "10", "--dry-run"])
            .output()
            .unwrap();
        assert_ok(&rust);
        let py = Command::new(ros_python())
            .arg(repo().join("tests/python/launch_file_check.py"))
            .arg(&path)
            .arg(mode)
            .arg("10")
            .output()
            .unwrap();
        assert_ok(&py);
        let a = graph_of(&serde_json::from_slice(&rust.stdout).unwrap());
        let b = graph_of(&serde_json::from_slice(&py.stdout).unwrap());
        assert_eq!(a.len(), b.len(), "node count");
        for ((fa, ba, aa), (fb, bb, ab)) in a.iter().zip(&b) {
            assert_eq!((fa, ba), (fb, bb));
            let sa = NodeSetup::from_args(role(ba), aa.clone()).unwrap();
            let sb = NodeSetup::from_args(role(bb), ab.clone()).unwrap();
            assert_eq!(sa.fqn(), *fa);
            assert_eq!(sb.fqn(), *fb);
            assert_eq!(
                (sa.agent, sa.mode, sa.period_ms),
                (sb.agent, sb.mode, sb.period_ms),
                "{fa}"
            );
            assert_eq!(sa.params, sb.params, "{fa}: parameters differ");
        }
    }
}
