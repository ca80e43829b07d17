//! Every node binary refuses every malformed scenario in params/invalid/
//! with exit code 2 and one line that names the parameter (issue 6).

use std::process::Command;

use ftc_tests::{binary, repo};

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
            let text = std::fs::read_to_string(f).unwrap();
            let want = text
                .lines()
                .find_map(|l| l.strip_prefix("# expect-param: "))
                .unwrap();
            let want = if want == "FILE" {
                f.display().to_string()
            } else {
                want.to_string()
            };
            let mut args = vec![
                "--ros-args".to_string(),
                "--params-file".to_string(),
                f.display().to_string(),
            ];
            if bin != "netsim_node" && bin != "recorder_node" {
                args.extend(["-p".to_string(), "agent:=1".to_string()]);
            }
            let o = Command::new(binary(bin))
                .args(&args)
                .env("ROS_DOMAIN_ID", "232")
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{bin} {}: {err}", f.display());
            assert!(
                err.contains(&format!("parameter '{want}'")),
                "{bin} {}: {err}",
                f.display()
            );
            assert_eq!(
                err.trim_end().lines().count(),
                1,
                "{bin} {}: {err}",
                f.display()
            );
            assert!(!err.contains("panicked"));
        }
    }
}
