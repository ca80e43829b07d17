//! `ftc sim`'s in-memory transport against the machines' message path:
//! the same agent, observer, controller and relay machines driven by
//! their messages (`Machine::handle` / `poll_output`, owned messages, the
//! relay's lockstep protocol with its step reports and checks), as the ROS
//! nodes drive them, but handed over in memory, on random scenarios. Both
//! must give the same trajectory, bit for bit, and the same counts.

use std::collections::VecDeque;

use agent_node::machine::{AgentIn, AgentMachine, AgentOut, Clocking, Delivery as AgentDelivery};
use controller_node::machine::Delivery as ControllerDelivery;
use controller_node::machine::{ControllerIn, ControllerMachine, ControllerOut};
use ftc_params::machine::Machine;
use ftc_params::rng::Rng;
use ftc_params::view::{Packet, Sequence};
use ftc_params::{agent_namespace, Model, ParamMap, ParamValue, Scenario};
use ftc_sim::collect::Cell;
use ftc_sim::output::{format_row, CsvRecorder};
use nalgebra::{Dim, Dyn};
use netsim_node::relay::{Config, Input, Output, Relay};
use observer_node::machine::{ObserverIn, ObserverMachine, ObserverOut};

/// A message in flight between two machines.
enum Msg {
    Relay(Input<Packet, Sequence>),
    Agent(usize, AgentIn<Sequence>),
    Observer(usize, ObserverIn),
    Controller(usize, ControllerIn<Packet>),
}

/// The run over the machines' messages, as trajectory.csv text, and the
/// arrival counts (sensor, actuator: accepted, stale, duplicate) and the
/// control sequences sent.
fn message_path<D: Dim + Copy>(sc: &Scenario, d: D) -> (String, [u64; 7])
where
    nalgebra::DefaultAllocator:
        nalgebra::allocator::Allocator<D, D> + nalgebra::allocator::Allocator<D>,
{
    let na = sc.dims.agents();
    let model = std::sync::Arc::new(Model::new(sc, d));
    let mut agents: Vec<AgentMachine<D, Sequence>> = (0..na)
        .map(|i| AgentMachine::new(sc, model.clone(), i, Clocking::Lockstep, None))
        .collect();
    let mut observers: Vec<ObserverMachine<D>> = (0..na)
        .map(|i| ObserverMachine::new(sc, model.clone(), i, false, None))
        .collect();
    let mut controllers: Vec<ControllerMachine<D, Packet>> = (1..na)
        .map(|i| ControllerMachine::new(sc, model.clone(), i, false, None))
        .collect();
    let mut relay: Relay<Packet, Sequence> = Relay::new(sc, Config::lockstep(), 0);
    let mut cells = vec![vec![Cell::default(); na]; sc.steps as usize];
    let mut q = VecDeque::new();
    for j in 0..na {
        let ns = agent_namespace(j);
        q.push_back(Msg::Relay(Input::Ready {
            node: format!("{ns}/agent"),
        }));
        q.push_back(Msg::Relay(Input::Ready {
            node: format!("{ns}/observer"),
        }));
        if j > 0 {
            q.push_back(Msg::Relay(Input::Ready {
                node: format!("{ns}/controller"),
            }));
        }
    }
    while let Some(m) = q.pop_front() {
        match m {
            Msg::Relay(input) => {
                relay.handle(input, 0);
                while let Some(o) = relay.poll_output() {
                    match o {
                        Output::Clock(k) => q.push_back(Msg::Agent(0, AgentIn::Clock(k))),
                        Output::Deliver { step, deliveries } => {
                            for dl in deliveries {
                                let r = dl.receiver;
                                q.push_back(Msg::Agent(
                                    r,
                                    AgentIn::Delivery(AgentDelivery {
                                        step,
                                        receiver: r as u32,
                                        sequences: dl.sequences,
                                        token: 0,
                                    }),
                                ));
                                q.push_back(Msg::Controller(
                                    r - 1,
                                    ControllerIn::Delivery(ControllerDelivery {
                                        step,
                                        receiver: r as u32,
                                        packets: dl.packets,
                                        token: 0,
                                    }),
                                ));
                            }
                        }
                        Output::Forward { .. } | Output::Republish | Output::StartTime(_) => {
                            unreachable!()
                        }
                        Output::LinkStats { .. } | Output::StepClosed { .. } => {}
                    }
                }
            }
            Msg::Agent(i, input) => {
                agents[i].handle(input, 0);
                while let Some(o) = agents[i].poll_output() {
                    match o {
                        AgentOut::Output(r) => {
                            q.push_back(Msg::Observer(i, ObserverIn::Output(r.clone())));
                            once(cell(&mut cells, r.step, i).output.replace(r));
                        }
                        AgentOut::State(s) => once(cell(&mut cells, s.step, i).state.replace(s)),
                        AgentOut::Log(..) => {}
                    }
                }
            }
            Msg::Observer(i, input) => {
                observers[i].handle(input, 0);
                let node = format!("{}/observer", agent_namespace(i));
                while let Some(o) = observers[i].poll_output() {
                    match o {
                        ObserverOut::Packet(p) => q.push_back(Msg::Relay(Input::Packet {
                            topic: i,
                            packet: p,
                        })),
                        ObserverOut::StepDone { step, sent } => {
                            q.push_back(done(&node, step, sent))
                        }
                        ObserverOut::Estimate(e) => {
                            once(cell(&mut cells, e.step, i).estimate.replace(e))
                        }
                        ObserverOut::Trigger(t) => {
                            once(cell(&mut cells, t.step, i).trigger.replace(t))
                        }
                        ObserverOut::Log(..) => {}
                    }
                }
            }
            Msg::Controller(c, input) => {
                controllers[c].handle(input, 0);
                let node = format!("{}/controller", agent_namespace(c + 1));
                while let Some(o) = controllers[c].poll_output() {
                    match o {
                        ControllerOut::Sequence(s) => q.push_back(Msg::Relay(Input::Sequence {
                            topic: c + 1,
                            sequence: s,
                        })),
                        ControllerOut::StepDone { step, sent } => {
                            q.push_back(done(&node, step, sent))
                        }
                    }
                }
            }
        }
    }
    assert!(relay.finished(), "the relay closed every step");
    assert_eq!(relay.counters().refused.total(), 0);
    let mut csv = CsvRecorder::new(&sc.dims).trajectory;
    for (k, row) in cells.iter().enumerate() {
        for (i, c) in row.iter().enumerate() {
            format_row(&mut csv, &c.row(k as u64, i).expect("a complete row"));
            csv.push('\n');
        }
    }
    let mut counts = [0; 7];
    for c in controllers.iter().map(|c| c.counters()) {
        counts[0] += c.arrivals_accepted;
        counts[1] += c.arrivals_stale;
        counts[2] += c.arrivals_duplicate;
        counts[6] += c.sequences;
    }
    for a in agents.iter().map(|a| a.counters()) {
        counts[3] += a.arrivals_accepted;
        counts[4] += a.arrivals_stale;
        counts[5] += a.arrivals_duplicate;
    }
    (csv, counts)
}

/// A node's step-done, to the relay.
fn done(node: &str, step: u64, sent: u32) -> Msg {
    let node = node.to_string();
    Msg::Relay(Input::StepDone { node, step, sent })
}

/// Each row of a cell comes once.
fn once<T>(before: Option<T>) {
    assert!(before.is_none(), "a row came twice");
}

/// The cell of agent `i` at `step`.
fn cell(cells: &mut [Vec<Cell>], step: u64, i: usize) -> &mut Cell {
    &mut cells[step as usize][i]
}

/// `ftc sim`'s run of `sc`: trajectory.csv text and the same counts.
fn in_memory<D: Dim + Copy>(sc: &Scenario, d: D) -> (String, [u64; 7])
where
    nalgebra::DefaultAllocator:
        nalgebra::allocator::Allocator<D, D> + nalgebra::allocator::Allocator<D>,
{
    let mut rec = CsvRecorder::new(&sc.dims);
    let sim = ftc_sim::run_all(sc, d, &mut rec);
    let (s, a) = (sim.sensor_arrivals(), sim.actuator_arrivals());
    assert_eq!((s.refused, a.refused), (0, 0));
    let counts = [
        s.accepted,
        s.stale,
        s.duplicate,
        a.accepted,
        a.stale,
        a.duplicate,
        sim.control_packets(),
    ];
    (rec.trajectory, counts)
}

/// A random variation of one of the shipped scenarios: network (delays,
/// loss, bursts, reordering, duplicates, seed), trigger law, packet inputs,
/// the ablations.
fn random_scenario(rng: &mut Rng) -> (String, Scenario) {
    let files = ["paper.yaml", "general.yaml", "ring6.yaml"];
    let file = files[(rng.next_u64() % files.len() as u64) as usize];
    let mut over = ParamMap::new();
    let mut set = |k: &str, v: ParamValue| {
        over.insert(k.to_string(), v);
    };
    set(
        "steps",
        ParamValue::Integer(60 + (rng.next_u64() % 80) as i64),
    );
    set(
        "network.seed",
        ParamValue::Integer((rng.next_u64() % 1000) as i64),
    );
    set("network_certificate", ParamValue::Bool(false));
    match rng.next_u64() % 3 {
        0 => set("network.delay", ParamValue::String("uniform".into())),
        1 => {
            set("network.delay", ParamValue::String("fixed".into()));
            set("network.delay_fixed", ParamValue::Integer(1));
        }
        _ => {}
    }
    if rng.next_u64().is_multiple_of(2) {
        set("network.loss", ParamValue::Double(0.3 * rng.uniform()));
    } else {
        set(
            "network.loss_model",
            ParamValue::String("gilbert_elliott".into()),
        );
        set("network.loss", ParamValue::Double(0.0));
        set("network.burst.p_good_bad", ParamValue::Double(0.2));
        set("network.burst.p_bad_good", ParamValue::Double(0.4));
    }
    set("network.reorder", ParamValue::Double(0.2 * rng.uniform()));
    set("network.duplicate", ParamValue::Double(0.2 * rng.uniform()));
    let laws = ["periodic", "paper", "predictive"];
    let law = laws[(rng.next_u64() % 3) as usize];
    set("trigger.law", ParamValue::String(law.into()));
    let inputs = ["held", "sequence"][(rng.next_u64() % 2) as usize];
    set("control.packet_inputs", ParamValue::String(inputs.into()));
    for k in [
        "control.delay_compensation",
        "control.prediction",
        "control.ftc",
    ] {
        set(k, ParamValue::Bool(!rng.next_u64().is_multiple_of(4)));
    }
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../params")
        .join(file);
    let sc = Scenario::load(&path, &over).unwrap_or_else(|e| panic!("{file} {over:?}: {e}"));
    (format!("{file} {over:?}"), sc)
}

#[test]
fn the_in_memory_transport_equals_the_message_path_on_random_scenarios() {
    let mut rng = Rng::new(20261215);
    let mut total = [0; 7];
    for _ in 0..40 {
        let (what, sc) = random_scenario(&mut rng);
        let d = Dyn(sc.dims.max_dim());
        let (t_mem, c_mem) = in_memory(&sc, d);
        let (t_msg, c_msg) = message_path(&sc, d);
        assert_eq!(c_mem, c_msg, "{what}");
        assert!(t_mem == t_msg, "trajectories differ: {what}");
        assert!(c_mem[0] > 0 && c_mem[3] > 0, "{what}: something was sent");
        for (t, c) in total.iter_mut().zip(c_mem) {
            *t += c;
        }
    }
    // Copies out of order and duplicated copies were among them.
    assert!(total.iter().all(|&c| c > 0), "{total:?}");
}
