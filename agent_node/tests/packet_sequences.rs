//! `control.packet_inputs: sequence`: the agent's output carries the
//! sequence it applies u(k) from (for its observer's packets); with held
//! inputs (the default) it carries none.

use agent_node::machine::{AgentIn, AgentMachine, AgentOut, Clocking, Delivery, Sequence};
use ftc_params::machine::Machine;
use ftc_params::{Model, Scenario};
use nalgebra::Const;

fn agent(inputs: &str) -> AgentMachine<Const<2>, Sequence> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/paper.yaml");
    let over =
        ftc_params::parse_overrides([format!("control.packet_inputs:={inputs}").as_str()]).unwrap();
    let sc = Scenario::load(&path, &over).unwrap();
    AgentMachine::new(
        &sc,
        Model::new(&sc, Const::<2>),
        1,
        Clocking::Lockstep,
        None,
    )
}

/// (step, u, control_stamp, control_index, control_sequence) of each output.
fn outputs(a: &mut AgentMachine<Const<2>, Sequence>) -> Vec<(u64, f64, i64, i32, Vec<f64>)> {
    std::iter::from_fn(|| a.poll_output())
        .filter_map(|o| match o {
            AgentOut::Output(r) => Some((
                r.step,
                r.u[0],
                r.control_stamp,
                r.control_index,
                r.control_sequence,
            )),
            _ => None,
        })
        .collect()
}

fn run(inputs: &str) -> Vec<(u64, f64, i64, i32, Vec<f64>)> {
    let mut a = agent(inputs);
    let delivery = |step: u64, sequences: Vec<Sequence>| {
        AgentIn::Delivery(Delivery {
            step,
            receiver: 1,
            sequences,
            token: 0,
        })
    };
    a.handle(delivery(0, vec![]), 0);
    let u = vec![0.5, -0.25, 0.125, 1.0];
    a.handle(
        delivery(
            2,
            vec![Sequence {
                agent: 1,
                generation_step: 1,
                horizon: 3,
                m: 1,
                u,
            }],
        ),
        0,
    );
    a.handle(delivery(1, vec![]), 0);
    for k in 3..8 {
        a.handle(delivery(k, vec![]), 0);
    }
    outputs(&mut a)
}

#[test]
fn outputs_carry_the_applied_sequence_with_sequence_packets() {
    let seq = run("sequence");
    assert_eq!(seq.len(), 8);
    let full = vec![0.5, -0.25, 0.125, 1.0];
    for (step, u, ks, idx, s) in &seq {
        if *step < 2 {
            assert_eq!((*ks, *idx, s.is_empty()), (-1, -1, true), "step {step}");
        } else {
            assert_eq!(*ks, 1);
            assert_eq!(s, &full, "step {step}");
            // u(k) = U[min(k - k*, tau_bar)], the element the packet's
            // receivers will predict for step k.
            assert_eq!(*idx as u64, (step - 1).min(3));
            assert_eq!(*u, s[*idx as usize]);
        }
    }
    // Held inputs: the same run, no sequence in the outputs.
    let held = run("held");
    assert_eq!(held.len(), 8);
    for (a, b) in held.iter().zip(&seq) {
        assert_eq!((a.0, a.1, a.2, a.3), (b.0, b.1, b.2, b.3));
        assert!(a.4.is_empty());
    }
}
