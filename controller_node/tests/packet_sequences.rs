//! `control.packet_inputs: sequence`: the controller predicts each source
//! with the sequence its packet carries, u(t) = U[min(t - k*, tau_bar)]
//! (docs/model.md, "Predictor variants"); the machine refuses a malformed
//! sequence and counts it.

use controller_node::machine::{ControllerIn, ControllerMachine, ControllerOut, Delivery, Packet};
use controller_node::{Controller, HeldSequence, PacketRef, Receive};
use ftc_params::machine::Machine;
use ftc_params::validate::Reject;
use ftc_params::{Model, ParamMap, Scenario};
use nalgebra::{Const, DVector, Vector2};

fn paper(inputs: &str) -> Scenario {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/paper.yaml");
    let over = ftc_params::parse_overrides([
        format!("control.packet_inputs:={inputs}").as_str(),
        "gains.coupling:=0.4",
    ])
    .unwrap();
    let mut map = ParamMap::new();
    map.extend(over);
    Scenario::load(&path, &map).unwrap()
}

/// Source j's packet: stamp, x_hat, u, and its sequence (k*, U).
struct Src {
    agent: usize,
    stamp: u64,
    x: Vector2<f64>,
    u: f64,
    seq: (u64, Vec<f64>),
}

fn sources() -> Vec<Src> {
    // Follower 1 of the paper: leader (pinned), itself, followers 2 and 3.
    vec![
        Src {
            agent: 0,
            stamp: 8,
            x: Vector2::new(1.0, 0.5),
            u: 0.0,
            seq: (0, vec![]),
        },
        Src {
            agent: 1,
            stamp: 7,
            x: Vector2::new(-0.5, 0.2),
            u: 0.3,
            seq: (5, vec![0.1, 0.3, -0.2, 0.7]),
        },
        Src {
            agent: 2,
            stamp: 6,
            x: Vector2::new(0.8, -1.0),
            u: -0.4,
            seq: (6, vec![-0.4, 0.9, 0.2, -0.6]),
        },
        Src {
            agent: 3,
            stamp: 8,
            x: Vector2::new(0.0, 2.0),
            u: 0.25,
            seq: (4, vec![0.5, -0.1, 0.05, 0.25]),
        },
    ]
}

/// The prediction written out with dense matrices: each source from its
/// stamp to k with the input it applies, then tau_bar steps of eq. (13)
/// (the own agent with the control just computed).
fn by_hand(sc: &Scenario, k: u64, with_seq: bool) -> Vec<f64> {
    let (a, b) = (&sc.a, &sc.b);
    let tb = sc.network.tau_bar as u64;
    let src = sources();
    let input = |s: &Src, t: u64| -> f64 {
        if with_seq && !s.seq.1.is_empty() {
            s.seq.1[((t - s.seq.0).min(tb)) as usize]
        } else {
            s.u
        }
    };
    let mut xbar: Vec<DVector<f64>> = src
        .iter()
        .map(|s| {
            let mut x = DVector::from_column_slice(s.x.as_slice());
            for t in s.stamp..k {
                x = a * &x + b * DVector::from_element(1, input(s, t));
            }
            x
        })
        .collect();
    let w = [
        sc.pinning[0],
        0.0,
        sc.adjacency[(0, 1)],
        sc.adjacency[(0, 2)],
    ];
    let mut out = Vec::new();
    for h in 0..=tb {
        let mut phi = DVector::zeros(2);
        for j in [0, 2, 3] {
            phi += (&xbar[1] - &xbar[j]) * w[j];
        }
        let u: DVector<f64> = &sc.k_gain * phi * (-sc.coupling);
        out.push(u[0]);
        for j in 0..4 {
            let uj = if j == 1 { u[0] } else { input(&src[j], k + h) };
            xbar[j] = a * &xbar[j] + b * DVector::from_element(1, uj);
        }
    }
    out
}

fn computed(sc: &Scenario, k: u64) -> Vec<f64> {
    let model = Model::new(sc, Const::<2>);
    let mut c = Controller::new(sc, &model, 1);
    let zero = model.zeros();
    for s in sources() {
        let (x, u) = (s.x, nalgebra::Vector1::new(s.u));
        let mut uu = model.zeros();
        uu[0] = u[0];
        let r = c.receive(
            k,
            PacketRef {
                agent: s.agent,
                stamp: s.stamp,
                x_hat: &x,
                f_a_hat: &zero,
                u: &uu,
                sequence: (!s.seq.1.is_empty()).then(|| HeldSequence {
                    stamp: s.seq.0,
                    u: &s.seq.1,
                }),
            },
        );
        assert_eq!(r, Receive::Accepted);
    }
    c.step(&model, k).unwrap().iter().map(|v| v[0]).collect()
}

#[test]
fn sources_are_predicted_with_the_sequences_their_packets_carry() {
    for k in [9, 12] {
        let sc = paper("sequence");
        let got = computed(&sc, k);
        let want = by_hand(&sc, k, true);
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-12, "k {k}: {got:?} vs {want:?}");
        }
        // With held inputs the same packets give another sequence: the
        // suite's law, held u.
        let held = paper("held");
        let got = computed(&held, k);
        let want_held = by_hand(&held, k, false);
        for (g, w) in got.iter().zip(&want_held) {
            assert!(
                (g - w).abs() < 1e-12,
                "k {k} held: {got:?} vs {want_held:?}"
            );
        }
        assert!(want
            .iter()
            .zip(&want_held)
            .any(|(a, b)| (a - b).abs() > 1e-6));
    }
}

#[test]
fn a_sequence_stamped_after_its_packet_or_of_the_wrong_length_is_refused() {
    let sc = paper("sequence");
    let model = Model::new(&sc, Const::<2>);
    let mut c = Controller::new(&sc, &model, 1);
    let x = Vector2::new(1.0, 0.0);
    let z = model.zeros();
    let pkt = |stamp: u64, seq: &'static [f64], ks: u64| PacketRef {
        agent: 2,
        stamp,
        x_hat: &x,
        f_a_hat: &z,
        u: &z,
        sequence: Some(HeldSequence { stamp: ks, u: seq }),
    };
    assert_eq!(
        c.receive(9, pkt(5, &[1.0, 2.0, 3.0, 4.0], 6)),
        Receive::BadSequence
    );
    assert_eq!(
        c.receive(9, pkt(5, &[1.0, 2.0, 3.0], 4)),
        Receive::BadSequence
    );
    assert_eq!(
        c.receive(9, pkt(5, &[1.0, 2.0, 3.0, 4.0], 5)),
        Receive::Accepted
    );
    assert_eq!(c.held_stamp(2), Some(5));
}

fn packet(agent: u32, stamp: u64) -> Packet {
    Packet {
        agent,
        stamp_step: stamp,
        x_hat: vec![1.0, 0.5],
        f_a_hat: vec![0.0],
        u: vec![0.0],
        control_stamp: 0,
        control_sequence: vec![0.1, 0.2, 0.3, 0.4],
    }
}

#[test]
fn the_machine_counts_malformed_sequences_and_uses_good_ones() {
    let sc = paper("sequence");
    let mut m: ControllerMachine<Const<2>, Packet> =
        ControllerMachine::new(&sc, Model::new(&sc, Const::<2>), 1, false, None);
    let delivery = |step: u64, packets: Vec<Packet>| {
        ControllerIn::Delivery(Delivery {
            step,
            receiver: 1,
            packets,
            token: 0,
        })
    };
    let mut short = packet(2, 0);
    short.control_sequence.pop();
    let mut nan = packet(2, 0);
    nan.control_sequence[1] = f64::NAN;
    let mut late = packet(2, 0);
    late.control_stamp = 1;
    let mut negative = packet(2, 0);
    negative.control_stamp = -1;
    for bad in [short, nan, late, negative] {
        m.handle(delivery(1, vec![bad]), 0);
    }
    let r = &m.counters().rejected;
    assert_eq!(
        [
            r.of(Reject::WrongLength),
            r.of(Reject::NotFinite),
            r.of(Reject::BadField)
        ],
        [1, 1, 2]
    );
    // Well-formed packets from every source: step 0, then a sequence at 1.
    m.handle(delivery(0, vec![]), 0);
    let all = [0, 1, 2, 3].map(|a| packet(a, 0)).to_vec();
    m.handle(delivery(1, all), 0);
    let outs: Vec<ControllerOut> = std::iter::from_fn(|| m.poll_output()).collect();
    assert!(outs
        .iter()
        .any(|o| matches!(o, ControllerOut::Sequence(s) if s.generation_step == 1)));
    assert_eq!(m.counters().arrivals_accepted, 4);
}
