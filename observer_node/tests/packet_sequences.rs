//! `control.packet_inputs: sequence`: the observer puts its agent's held
//! sequence into its packets and refuses a malformed one.

use ftc_params::machine::Machine;
use ftc_params::validate::Reject;
use ftc_params::{Model, Scenario};
use nalgebra::Const;
use observer_node::machine::{ObserverIn, ObserverMachine, ObserverOut, OutputRow};

fn observer() -> ObserverMachine<Const<2>> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/paper.yaml");
    let over =
        ftc_params::parse_overrides(["control.packet_inputs:=sequence", "trigger.law:=periodic"])
            .unwrap();
    let sc = Scenario::load(&path, &over).unwrap();
    ObserverMachine::new(&sc, Model::new(&sc, Const::<2>), 1, false, None)
}

fn output(step: u64, stamp: i64, seq: Vec<f64>) -> ObserverIn {
    ObserverIn::Output(OutputRow {
        step,
        y: vec![0.1, 0.2],
        u: vec![0.5],
        control_stamp: stamp,
        control_index: 0,
        control_sequence: seq,
    })
}

#[test]
fn packets_carry_the_agents_sequence() {
    let mut o = observer();
    o.handle(output(0, -1, vec![]), 0);
    o.handle(output(1, 0, vec![0.5, 0.1, 0.2, 0.3]), 0);
    let packets: Vec<(u64, i64, Vec<f64>)> = std::iter::from_fn(|| o.poll_output())
        .filter_map(|x| match x {
            ObserverOut::Packet(p) => Some((p.stamp_step, p.control_stamp, p.control_sequence)),
            _ => None,
        })
        .collect();
    assert_eq!(packets, [(0, -1, vec![]), (1, 0, vec![0.5, 0.1, 0.2, 0.3])]);
}

#[test]
fn malformed_sequences_are_refused_and_counted() {
    let mut o = observer();
    o.handle(output(0, 0, vec![0.5, 0.1, 0.2]), 0); // (tau_bar + 1) m = 4
    o.handle(output(0, 0, vec![0.5, f64::INFINITY, 0.2, 0.3]), 0);
    o.handle(output(0, 1, vec![0.5, 0.1, 0.2, 0.3]), 0); // stamped after step 0
    o.handle(output(0, -1, vec![0.5, 0.1, 0.2, 0.3]), 0);
    let r = &o.counters().rejected;
    assert_eq!(
        [
            r.of(Reject::WrongLength),
            r.of(Reject::NotFinite),
            r.of(Reject::BadField)
        ],
        [1, 1, 2]
    );
    assert_eq!(o.next_step(), 0);
    o.handle(output(0, 0, vec![0.5, 0.1, 0.2, 0.3]), 0);
    assert_eq!(o.next_step(), 1);
}
