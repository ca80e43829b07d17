//! `ftc bench-dds --scale` (issue 11 item 5) at its smallest: one grouping,
//! 4 followers, 50 realtime steps and the lockstep paper example; the JSON
//! has every field with sane values. No timing is asserted.

use ftc_tests::{binary, domain, json, repo, temp_dir};

#[test]
fn bench_dds_scale_writes_the_table_the_json_and_the_figure() {
    let d = domain();
    let out = temp_dir("bench-scale");
    let o = std::process::Command::new(binary("ftc"))
        .current_dir(repo())
        .args([
            "bench-dds",
            "--scale",
            "--sizes",
            "4",
            "--groups",
            "agent",
            "--steps",
            "50",
            "--repeat",
            "1",
            "--out",
        ])
        .arg(&out)
        .env("ROS_DOMAIN_ID", d.id.to_string())
        .output()
        .expect("ftc bench-dds");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("| grouping | N | nodes |"), "{stdout}");
    let j = json(&out.join("scale.json"));
    assert_eq!(j["steps"], 50);
    assert_eq!(j["period_ms"], 10.0);
    let rows = j["realtime"].as_array().expect("realtime rows");
    assert_eq!(rows.len(), 1);
    let r = &rows[0];
    assert_eq!(r["group"], "agent");
    assert_eq!(r["followers"], 4);
    assert_eq!(r["ok"], true, "{r}");
    // 3 N + 3 nodes; a process per agent, the relay's and the launcher's.
    assert_eq!(r["nodes"], 15);
    assert_eq!(r["processes"].as_f64(), Some(7.0));
    assert!(r["deadline_misses"].is_number(), "{r}");
    assert!(r["late_deliveries"].is_number(), "{r}");
    assert!(r["ready_seconds"].as_f64().unwrap() > 0.0, "{r}");
    assert!(r["cpu_ms_per_step"].as_f64().unwrap() > 0.0, "{r}");
    assert!(r["max_rss_mb"].as_f64().unwrap() > 1.0, "{r}");
    assert!(r["mean_rss_mb"].as_f64().unwrap() > 1.0, "{r}");
    assert!(r["max_rss_growth_kb"].is_number(), "{r}");
    // The run's own launch.json: every process sampled at step 0 and the end.
    let l = json(&out.join("runs/agent_4_0/launch.json"));
    assert!(l["ready_seconds"].as_f64().unwrap() > 0.0);
    let procs = l["resources"]["processes"].as_array().expect("processes");
    assert_eq!(procs.len(), 7, "{procs:?}");
    assert!(procs.iter().all(|p| p["hwm_kb"].as_u64().unwrap() > 0));
    // The CPU is counted over the run: from step 0 (at most the relay's
    // 0.5 s start margin before it) to its end, as `run_seconds`.
    let (run, window) = (
        l["run_seconds"].as_f64(),
        l["resources"]["seconds"].as_f64(),
    );
    let (run, window) = (run.unwrap(), window.expect("resources.seconds"));
    assert!(
        window >= run - 0.05 && window <= run + 1.0,
        "CPU counted over {window} s of a run of {run} s"
    );
    // The lockstep paper example, without and with the recorder.
    let lock = j["lockstep"].as_array().expect("lockstep rows");
    assert_eq!(lock.len(), 2);
    for l in lock {
        assert!(l["steps_per_second"].as_f64().unwrap() > 0.0, "{l}");
    }
    assert!(std::fs::metadata(out.join("scale.png")).unwrap().len() > 1000);
    assert!(out.join("scale.svg").exists());
}
