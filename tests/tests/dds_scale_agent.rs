//! Issue 11's second modest scale case in the tests: a 64-follower graph
//! with one process per agent (`--group agent`: each agent's agent,
//! observer and controller nodes on one participant; 195 nodes in 66
//! processes, 67 DDS participants with the launcher's) comes up and
//! completes in realtime with every row. Alone in its test binary, as
//! `dds_scale_node.rs`. Not timed. The period is PERIOD_MS, not the
//! benchmark's 10 ms: at 10 ms this graph needs about as much CPU per
//! step as two cores have on the Xeon VM of the README's numbers (19.9 ms
//! per 10 ms step) and more on the slower "AMD EPYC" VM of this machine
//! kind; `ftc bench-dds --scale` reports that case's misses.

use ftc_tests::{assert_launched, json, launch, ring_chords_scenario, temp_dir};

const PERIOD_MS: &str = "100";

#[test]
fn a_64_follower_graph_with_a_process_per_agent_comes_up_and_completes_in_realtime() {
    let t = temp_dir("scale-agent-64");
    let file = ring_chords_scenario(&t, 64);
    let out = t.join("run");
    let o = launch(
        file.to_str().unwrap(),
        &out,
        &[
            "--group",
            "agent",
            "--mode",
            "realtime",
            "--period-ms",
            PERIOD_MS,
            "--steps",
            "200",
            "--no-record",
            "--discovery-timeout",
            "150",
        ],
    );
    assert_launched(&o);
    let l = json(&out.join("launch.json"));
    assert_eq!(l["group"], "agent", "{l}");
    assert_eq!(l["nodes"], 195, "{l}");
    assert_eq!(l["processes"], 66, "{l}");
    assert_eq!(l["steps"], 200, "{l}");
    assert!(l["ready_seconds"].as_f64().is_some_and(|r| r > 0.0), "{l}");
    // Every row of every agent and step: 65 agents, 200 steps.
    let rows = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    assert_eq!(rows.lines().count(), 1 + 65 * 200, "trajectory.csv rows");
}
