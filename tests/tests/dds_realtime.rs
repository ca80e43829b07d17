//! Realtime mode over DDS (issue 3): the paper's example at a 10 ms period
//! completes without deadline misses, its summary within stated
//! tolerances of lockstep's. Alone in its test binary, so no other DDS test
//! competes with it for the two cores while it runs against the wall clock.

use ftc_tests::{assert_launched, json, launch, sim, temp_dir};

/// Every overrun of 1 ms or more of a 1 ms sleep while `f` ran, as (wall
/// clock ns when it ended, overrun): how much the machine itself stalled a
/// thread of normal priority (this process is not part of the graph).
fn with_stall_probe<T>(f: impl FnOnce() -> T) -> (T, Vec<(u64, std::time::Duration)>) {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
    let stop = Arc::new(AtomicBool::new(false));
    let probe = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || {
            let mut late = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                let t = Instant::now();
                std::thread::sleep(Duration::from_millis(1));
                let over = t.elapsed().saturating_sub(Duration::from_millis(1));
                if over >= Duration::from_millis(1) {
                    let now = SystemTime::now().duration_since(UNIX_EPOCH).unwrap();
                    late.push((now.as_nanos() as u64, over));
                }
            }
            late
        })
    };
    let r = f();
    stop.store(true, Ordering::Relaxed);
    (r, probe.join().unwrap())
}

/// Zero deadline misses at 10 ms. A follower runs its step when the
/// relay's delivery arrives (at the latest half a period in), so it misses
/// only if its process is not scheduled for half a period; on a shared
/// 2-core machine that happens now and then whatever the suite does (the
/// whole VM stalls). A run with misses is repeated, at most 6 times, only
/// if a probe thread of this test saw the machine stall (a 1 ms sleep
/// overrunning by 3 ms or more) while the steps ran; a miss without such a
/// stall fails at once, and so do misses in every attempt. (4 attempts
/// until 2026-12-17, when a fresh-clone CI on a 2-core "AMD EPYC" VM had
/// 1-4 misses in each of 4, each with stalls of 12-24 ms.)
#[test]
fn realtime_10ms_has_no_deadline_misses_and_tracks_lockstep() {
    let t = temp_dir("rt");
    sim("paper", &t.join("sim"), &[]);
    let stall_limit = std::time::Duration::from_millis(3);
    let mut stalls = Vec::new();
    let l = loop {
        let out = t.join(format!("rt{}", stalls.len()));
        let (o, late) = with_stall_probe(|| {
            launch("paper", &out, &["--mode", "realtime", "--period-ms", "10"])
        });
        assert_launched(&o);
        let l: serde_json::Value = json(&out.join("launch.json"));
        let misses = l["deadline_misses"].as_u64().unwrap();
        // The longest stall while the steps ran (not while 16 processes
        // started).
        let t0 = l["start_time_ns"].as_u64().unwrap();
        let t1 = t0 + 301 * 10_000_000;
        let stall = late
            .iter()
            .filter(|(t, over)| *t >= t0 && *t - over.as_nanos() as u64 <= t1)
            .map(|(_, over)| *over)
            .max()
            .unwrap_or_default();
        println!(
            "attempt {}: {misses} deadline misses; the probe's longest stall during the steps: {stall:?}",
            stalls.len() + 1
        );
        if misses == 0 {
            std::fs::rename(&out, t.join("rt")).unwrap();
            break l;
        }
        assert!(
            stall >= stall_limit,
            "{misses} deadline misses while the machine never stalled a thread for {stall_limit:?} \
             (longest {stall:?}): {l}"
        );
        stalls.push(stall);
        assert!(
            stalls.len() < 6,
            "deadline misses in 6 runs, each with the machine stalling (longest stalls {stalls:?}): {l}"
        );
    };
    assert_eq!(l["rejected_messages"], 0, "{l}");
    // run_seconds counts steps 0..end: about 300 periods of 10 ms.
    let secs = l["run_seconds"].as_f64().unwrap();
    assert!((2.4..=9.0).contains(&secs), "run_seconds {secs}: {l}");
    let a: serde_json::Value = json(&t.join("rt/summary.json"));
    let b: serde_json::Value = json(&t.join("sim/summary.json"));
    let f = |v: &serde_json::Value, k: &str| v["overall"][k].as_f64().unwrap();
    // Tolerances stated in the README: rate within 5 points, errors within 5%.
    assert!((f(&a, "transmission_rate") - f(&b, "transmission_rate")).abs() < 0.05);
    for k in ["rms_tracking_error", "max_tracking_error_settled"] {
        let (x, y) = (f(&a, k), f(&b, k));
        assert!(
            (x - y).abs() <= 0.05 * y.abs().max(0.01),
            "{k}: realtime {x} vs lockstep {y}"
        );
    }
    assert_eq!(a["steps"], 300);
}
