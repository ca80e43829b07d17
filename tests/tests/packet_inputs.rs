//! Issue 9, item 6: packets that carry the sender's held control sequence
//! (`control.packet_inputs: sequence`), so receivers predict each source
//! with the inputs it will really apply, u(t) = U[min(t - k*, tau_bar)].
//!
//! The certificate of that loop (`netloop::NetLoop::sequence_matrix`) is
//! the rate the suite's own run shows; it is wider than the held-input
//! loop's; and the graph over DDS runs it exactly as `ftc sim` does.

use ftc_params::netloop::{all_pairs, NetLoop, Predictor};
use ftc_params::PacketInputs;
use ftc_tests::rate::{run_track, slope, window};
use ftc_tests::{fault_free, read, sim};

fn periodic_fixed(ts: u32, ta: u32, c: &str, inputs: &str) -> Vec<String> {
    let mut over = ftc_tests::periodic_fixed(ts, ta, c);
    over.push(format!("control.packet_inputs:={inputs}"));
    over
}

#[test]
fn sequence_packets_decay_or_grow_at_their_certified_rate() {
    let mut checked = 0;
    let mut differs = 0;
    // general at c = 0.6 grows at 1.30 per step with two modes of nearly
    // that size beating: the ~50 steps it spends in [1e-10, 1e6] are too
    // short to average the beat (the rate over 100 steps is the certified
    // one), so its largest c is 0.45, as in network_stability.rs.
    for (file, large_c) in [("paper.yaml", "0.6"), ("general.yaml", "0.45")] {
        for (ts, ta) in [(1, 1), (3, 1), (2, 3)] {
            for c in ["auto", "0.3", large_c] {
                let sc = fault_free(file, &periodic_fixed(ts, ta, c, "sequence")).unwrap();
                assert_eq!(sc.control.packet_inputs, PacketInputs::Sequence);
                let held = fault_free(file, &periodic_fixed(ts, ta, c, "held")).unwrap();
                if (held.radii.network - sc.radii.network).abs() > 1e-3 {
                    differs += 1;
                }
                let pts = window(&run_track(&sc));
                assert!(
                    pts.len() >= 24,
                    "{file} ({ts}, {ta}) c = {c}: too few steps"
                );
                let want = sc.radii.network.ln();
                let later = slope(&pts[pts.len() / 2..]);
                assert!(
                    (later - want).abs() <= 0.02,
                    "{file} ({ts}, {ta}) c = {c}: log rate {later:.4} over the later half, log certified {want:.4}"
                );
                if pts.len() >= 80 {
                    let whole = slope(&pts);
                    assert!(
                        (whole - want).abs() <= 0.02,
                        "{file} ({ts}, {ta}) c = {c}: log rate {whole:.4}, log certified {want:.4}"
                    );
                }
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 18);
    // The option changes the loop (and its certificate) where c is large.
    assert!(differs >= 6, "only {differs} of 18 certificates differ");
}

#[test]
fn sequence_packets_widen_the_certified_range_of_c() {
    for (file, tau_bar) in [("paper.yaml", 3), ("general.yaml", 4), ("ring6.yaml", 3)] {
        let sc = fault_free::<&str>(file, &[]).unwrap();
        let pairs = all_pairs(tau_bar);
        let mut nl = NetLoop::of(&sc);
        nl.tau_bar = tau_bar;
        let held = nl.largest_stable_coupling(&pairs, 1.0).unwrap();
        nl.predictor = Predictor::SenderSequence;
        let seq = nl.largest_stable_coupling(&pairs, 1.0).unwrap();
        assert!(seq > held, "{file}: {seq} vs {held}");
    }
    // c = 0.6 on the paper's system: refused with held inputs, certified
    // (and run) with sequences.
    let over = |inputs: &str| {
        vec![
            "gains.coupling:=0.6".to_string(),
            format!("control.packet_inputs:={inputs}"),
        ]
    };
    let e = fault_free("paper.yaml", &over("held")).unwrap_err();
    assert!(e.contains("networked-loop spectral radius 1.06"), "{e}");
    let sc = fault_free("paper.yaml", &over("sequence")).unwrap();
    assert!(sc.radii.network < 0.94, "{}", sc.radii.network);
    let bad = fault_free("paper.yaml", &over("sequences")).unwrap_err();
    assert!(bad.contains("control.packet_inputs"), "{bad}");
    assert!(bad.contains("held, sequence"), "{bad}");
}

/// The graph over DDS (random delays, loss, event-triggered packets with
/// sequences in them) is the same run as `ftc sim`, byte for byte.
#[test]
fn lockstep_graph_with_sequence_packets_equals_sim() {
    let t = ftc_tests::lockstep_equals_sim_in(
        "seq-packets",
        "paper",
        &[
            "-p",
            "control.packet_inputs:=sequence",
            "-p",
            "gains.coupling:=0.6",
            "--steps",
            "300",
        ],
    );
    // The packets on the wire carry the sequences (read back from the bag
    // by the independent Python reader, with the types of msgs/msg).
    let rows = ftc_tests::bag_fields(
        &t.join("dds/bag"),
        "/follower_2/packet",
        "stamp_step,control_stamp",
    );
    assert!(rows.len() > 10, "{} packets", rows.len());
    let with_seq = rows.iter().filter(|r| r[1] >= 0).count();
    assert!(
        with_seq + 5 > rows.len(),
        "{with_seq} of {} carry a sequence",
        rows.len()
    );
    assert!(
        rows.iter().all(|r| r[1] <= r[0]),
        "a sequence stamped after its packet"
    );
    // And the option mattered: the held-input run of the same c differs.
    sim(
        "paper",
        &t.join("held"),
        &[
            "-p",
            "gains.coupling:=0.6",
            "-p",
            "allow_unstable:=true",
            "--steps",
            "300",
        ],
    );
    assert!(read(&t.join("held/trajectory.csv")) != read(&t.join("sim/trajectory.csv")));
}
