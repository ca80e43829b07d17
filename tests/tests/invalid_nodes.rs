//! Every node binary refuses every malformed scenario in params/invalid/
//! with exit code 2 and one line that names the parameter (issue 6).

use ftc_tests::{assert_refused, expected_param, node_output, repo};

#[test]
fn every_node_binary_refuses_every_invalid_file() {
    let dir = repo().join("params/invalid");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(files.len() >= 30);
    for bin in [
        "agent_node",
        "observer_node",
        "controller_node",
        "netsim_node",
        "recorder_node",
    ] {
        for f in &files {
            let want = expected_param(f);
            let mut args = vec![
                "--ros-args".to_string(),
                "--params-file".to_string(),
                f.display().to_string(),
            ];
            if bin != "netsim_node" && bin != "recorder_node" {
                args.extend(["-p".to_string(), "agent:=1".to_string()]);
            }
            let o = node_output(bin, &args, "232");
            assert_refused(&o, &want, &format!("{bin} {}", f.display()));
        }
    }
}
