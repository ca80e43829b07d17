//! Issue 11's modest scale case in the tests (the big realtime graphs are
//! in `ftc bench-dds --scale`): a 32-follower graph with one process per
//! node (99 node processes and the launcher, 100 DDS participants on one
//! host) comes up and completes in realtime. Before RustDDS patch 20
//! (third_party/README.md) each of its processes received 17 000-35 000
//! SPDP samples while the graph came up and the last nodes were READY
//! after 39-46 s on a quiet 2-core machine, or never on a busy one; after it
//! about 20 s. Alone in its test binary, so that no other test's graph
//! shares the cores with these 100 processes. Not timed: what it checks is
//! that the graph comes up, steps and loses no row (the launcher fails a
//! run with a row missing), not how fast. The period is 50 ms, not the
//! benchmark's 10 ms: on a 2-core "AMD EPYC" VM of this machine kind
//! (2026-12-17) these 99 processes need more CPU per 10 ms step than two
//! cores have (the run fell 8 s behind and lost rows in 4 of 4 runs, as it
//! must when the writers' 64-sample history runs out); 10 ms belongs to
//! `ftc bench-dds --scale`, which reports the misses instead of failing.

use ftc_tests::{assert_launched, json, launch, ring_chords_scenario, temp_dir};

#[test]
fn a_32_follower_graph_with_a_process_per_node_comes_up_and_completes_in_realtime() {
    let t = temp_dir("scale-node-32");
    let file = ring_chords_scenario(&t, 32);
    let out = t.join("run");
    let o = launch(
        file.to_str().unwrap(),
        &out,
        &[
            "--group",
            "node",
            "--mode",
            "realtime",
            "--period-ms",
            "50",
            "--steps",
            "300",
            "--no-record",
            "--discovery-timeout",
            "150",
        ],
    );
    assert_launched(&o);
    let l = json(&out.join("launch.json"));
    assert_eq!(l["group"], "node", "{l}");
    assert_eq!(l["nodes"], 99, "{l}");
    assert_eq!(l["processes"], 99, "{l}");
    assert_eq!(l["steps"], 300, "{l}");
    assert!(l["ready_seconds"].as_f64().is_some_and(|r| r > 0.0), "{l}");
    // Every row of every agent and step: 33 agents, 300 steps.
    let rows = std::fs::read_to_string(out.join("trajectory.csv")).unwrap();
    assert_eq!(rows.lines().count(), 1 + 33 * 300, "trajectory.csv rows");
}
