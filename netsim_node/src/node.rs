//! The relay as a ROS 2 node (`/netsim`): the transport of the machine
//! [`Relay`] (`relay.rs`, where every rule is). In: `/<agent>/packet`,
//! `/follower_i/control`, `/ftc/step_done`, `/ftc/ready`, `/clock` (with
//! use_sim_time), run-time loss parameters (`network.loss`,
//! `network.sensor.loss`, `network.actuator.loss`). Out: `/clock`,
//! `/follower_i/control_in` and `/follower_i/packets_in` (one delivery per
//! receiver per step, empty or not), `/netsim/link_stats`,
//! `/ftc/step_closed`, `/diagnostics`.
//!
//! This file only turns messages into the machine's inputs and its outputs
//! into messages; [`ftc_rosnode::runner::run`] drives it, as every node.

use ftc_msgs::builtin_interfaces::Time;
use ftc_msgs::ftc_msgs::{
    ControlDelivery, ControlSequence, LinkStats, LinkStatsArray, PacketDelivery, StepDone,
    TriggerPacket,
};
use ftc_msgs::rosgraph_msgs::Clock;
use ftc_params::{agent_namespace, ParamValue};
use ftc_rosnode::bus::Pub;
use ftc_rosnode::host::as_f64;
use ftc_rosnode::run::NodeFuture;
use ftc_rosnode::runner::{self, Wiring};
use ftc_rosnode::setup::{Mode, NodeSetup};
use ftc_rosnode::time::{step_of, wall_ns, Schedule};
use ftc_rosnode::topics::{self, QosClass};
use ftc_rosnode::NodeHost;
use ros2_client::{Context, ParameterValue};
use tokio::sync::watch;

use crate::relay::{self, Config, Input, Output, Pace, Relay};

pub use crate::relay::{COLLECTOR_WINDOW, SETTABLE};

type RelayMachine = Relay<TriggerPacket, ControlSequence>;
type RelayInput = Input<TriggerPacket, ControlSequence>;
type RelayOutput = Output<TriggerPacket, ControlSequence>;

pub fn validate_param(name: &str, v: &ParameterValue) -> Result<(), String> {
    match as_f64(v) {
        Some(p) if (0.0..=1.0).contains(&p) => Ok(()),
        Some(p) => Err(format!("{name} = {p} is not a probability in [0, 1]")),
        None => Err(format!("{name} must be a number in [0, 1]")),
    }
}

pub fn run(ctx: Context, setup: NodeSetup, stop: watch::Receiver<bool>) -> NodeFuture {
    Box::pin(run_relay(ctx, setup, stop))
}

/// The machine's configuration from the node's parameters.
fn config(setup: &NodeSetup) -> Config {
    let realtime = setup.mode == Mode::Realtime;
    // The relay is the step clock: in lockstep it advances /clock when every
    // node has finished the step; in realtime it publishes /clock each
    // period. With use_sim_time it follows someone else's /clock instead.
    let pace = if setup.use_sim_time {
        Pace::SimTime { realtime }
    } else if realtime {
        let period_ns = Schedule::new(0, setup.period_ms).period_ns;
        // Given by hand (or to a respawned relay): step 0 at that time;
        // otherwise fixed once every node is up (`/ftc/start_time`).
        match setup.start_time_ns {
            Some(start_ns) => Pace::Realtime {
                start_ns,
                period_ns,
            },
            None => Pace::RealtimeOnReady {
                period_ns,
                margin_ns: relay::START_MARGIN_MS * 1_000_000,
            },
        }
    } else {
        Pace::Lockstep
    };
    let p = &setup.params;
    Config {
        pace,
        collector: match p.get("collector") {
            Some(ParamValue::String(c)) if !c.is_empty() => Some(c.clone()),
            _ => None,
        },
        expected_nodes: match p.get("expected_nodes") {
            Some(ParamValue::StringArray(extra)) => extra.clone(),
            _ => Vec::new(),
        },
        passthrough: matches!(p.get("passthrough"), Some(ParamValue::Bool(true))),
        resume: setup.resume_step(),
    }
}

/// The relay's publishers, and what it delivered last.
struct Topics {
    packets: Vec<Pub<PacketDelivery>>,
    control: Vec<Pub<ControlDelivery>>,
    stats: Pub<LinkStatsArray>,
    closed: Pub<StepDone>,
    clock: Option<Pub<Clock>>,
    /// Realtime: the wall-clock time of step 0, once fixed.
    start: Option<Pub<Clock>>,
    /// The last deliveries, sent again if the graph stalls (a sample lost
    /// while a peer restarted); receivers drop the copies.
    last: Vec<(PacketDelivery, ControlDelivery)>,
    /// The run token written in every delivery (`-p run_token`; 0: none).
    token: u64,
}

impl Topics {
    fn new(
        host: &mut NodeHost,
        followers: usize,
        use_sim_time: bool,
        realtime: bool,
        token: Option<u64>,
    ) -> Result<Topics, String> {
        let mut packets = Vec::new();
        let mut control = Vec::new();
        for i in 1..=followers {
            let ns = agent_namespace(i);
            let name = format!("{ns}/{}", topics::PACKETS_IN);
            packets.push(host.publisher(&name, QosClass::Deliveries)?);
            let name = format!("{ns}/{}", topics::CONTROL_IN);
            control.push(host.publisher(&name, QosClass::Deliveries)?);
        }
        Ok(Topics {
            packets,
            control,
            stats: host.publisher(topics::LINK_STATS, QosClass::Step)?,
            closed: host.publisher(topics::STEP_CLOSED, QosClass::Step)?,
            clock: match use_sim_time {
                true => None,
                false => Some(host.publisher(topics::CLOCK, QosClass::Clock)?),
            },
            start: match realtime {
                true => Some(host.publisher(topics::START_TIME, QosClass::Clock)?),
                false => None,
            },
            last: Vec::new(),
            token: token.unwrap_or(0),
        })
    }

    /// One delivery per receiver and channel. Agents first: their step is
    /// the longer path to the step's end (agent, observer, relay);
    /// controllers answer the relay directly.
    fn deliver(
        &mut self,
        host: &mut NodeHost,
        k: u64,
        deliveries: Vec<relay::Delivery<TriggerPacket, ControlSequence>>,
    ) {
        let header = host.header(k);
        // The last step's messages take this step's in place (their
        // headers' memory reused); one entry per receiver.
        self.last.resize_with(deliveries.len(), Default::default);
        for ((p, c), d) in self.last.iter_mut().zip(deliveries) {
            let receiver = d.receiver as u32;
            let mut h = std::mem::take(&mut p.header);
            h.clone_from(&header);
            *p = PacketDelivery {
                header: h,
                step: k,
                receiver,
                packets: d.packets,
                run_token: self.token,
            };
            let mut h = std::mem::take(&mut c.header);
            h.clone_from(&header);
            *c = ControlDelivery {
                header: h,
                step: k,
                receiver,
                sequences: d.sequences,
                run_token: self.token,
            };
        }
        for (i, (_, c)) in self.last.iter().enumerate() {
            host.publish(&self.control[i], c.clone());
        }
        for (i, (p, _)) in self.last.iter().enumerate() {
            host.publish(&self.packets[i], p.clone());
        }
    }

    fn link_stats(&mut self, host: &mut NodeHost, relay: &RelayMachine, step: u64) {
        let links = relay
            .link_reports()
            .map(|r| LinkStats {
                channel: r.link.channel.name().to_string(),
                from_agent: r.link.from as u32,
                to_agent: r.link.to as u32,
                sent: r.link.stats.sent,
                dropped: r.link.stats.dropped,
                duplicated: r.link.stats.duplicated,
                reordered: r.link.stats.reordered,
                delivered: r.handed.delivered,
                late: r.handed.late,
                delay_histogram: r.link.stats.delay_histogram.clone(),
            })
            .collect();
        let m = LinkStatsArray {
            header: host.header(step),
            step,
            links,
        };
        host.publish(&self.stats, m);
    }
}

impl Wiring<RelayMachine> for Topics {
    fn publish(&mut self, host: &mut NodeHost, relay: &RelayMachine, o: RelayOutput) {
        match o {
            Output::Clock(k) => {
                if let Some(p) = &self.clock {
                    let clock = Time::of_step(k, host.sample_ns);
                    host.publish(p, Clock { clock });
                }
            }
            Output::Deliver { step, deliveries } => self.deliver(host, step, deliveries),
            Output::Forward { receiver, packet } => {
                let m = PacketDelivery {
                    header: packet.header.clone(),
                    step: packet.stamp_step,
                    receiver: receiver as u32,
                    packets: vec![packet],
                    run_token: self.token,
                };
                host.publish(&self.packets[receiver - 1], m);
            }
            Output::LinkStats { step } => self.link_stats(host, relay, step),
            Output::StepClosed { step } => {
                let m = StepDone {
                    header: host.header(step),
                    node: host.fqn().to_string(),
                    step,
                    sent: 0,
                };
                host.publish(&self.closed, m);
            }
            Output::StartTime(t) => {
                let clock = Time::of_step(t, 1);
                if let Some(p) = &self.start {
                    host.publish(p, Clock { clock });
                }
                host.log(
                    log::Level::Info,
                    &format!("every node is up: step 0 at {t} ns (wall clock)"),
                );
            }
            Output::Republish => {
                for (i, (p, c)) in self.last.iter().enumerate() {
                    host.publish(&self.packets[i], p.clone());
                    host.publish(&self.control[i], c.clone());
                }
            }
        }
    }

    /// A loss parameter set at run time (already validated: a number).
    fn param(&self, name: &str, value: &ParamValue) -> Option<RelayInput> {
        let p = match value {
            ParamValue::Double(p) => *p,
            ParamValue::Integer(i) => *i as f64,
            _ => return None,
        };
        let channel = relay::loss_channel(name);
        Some(Input::SetLoss { channel, p })
    }

    /// The last link counters, with the final diagnostics.
    fn at_end(&mut self, host: &mut NodeHost, relay: &RelayMachine) {
        self.link_stats(host, relay, relay.closed().saturating_sub(1));
    }
}

async fn run_relay(
    ctx: Context,
    setup: NodeSetup,
    stop: watch::Receiver<bool>,
) -> Result<(), String> {
    let sc = &setup.scenario;
    let mut host = NodeHost::new(&ctx, &setup, SETTABLE, validate_param)?;
    // The subscriptions (every sample an input of the machine; undecodable
    // READY and /clock samples are not counted).
    let mut packets = Vec::new();
    let mut controls = Vec::new();
    for j in 0..sc.dims.agents() {
        let ns = agent_namespace(j);
        let name = format!("{ns}/{}", topics::PACKET);
        packets.push(host.subscription::<TriggerPacket>(&name, QosClass::Step)?);
        if j > 0 {
            let name = format!("{ns}/{}", topics::CONTROL);
            controls.push(host.subscription::<ControlSequence>(&name, QosClass::Step)?);
        }
    }
    // Many writers each: the reader keeps every writer's history, so a
    // respawned relay gets each one's step-done of the step it resumes at,
    // even from a node that has gone past it.
    let agents = sc.dims.agents();
    let reporters = agents + sc.dims.followers + 1;
    let done = host.subscription_of::<StepDone>(topics::STEP_DONE, QosClass::Step, reporters)?;
    let ready = host.subscription_of::<StepDone>(
        topics::READY,
        QosClass::Step,
        topics::graph_nodes_at_most(agents),
    )?;
    let clock = setup
        .use_sim_time
        .then(|| host.subscription::<Clock>(topics::CLOCK, QosClass::Clock))
        .transpose()?;
    let realtime = setup.mode == Mode::Realtime;
    let wiring = Topics::new(
        &mut host,
        sc.dims.followers,
        setup.use_sim_time,
        realtime,
        setup.run_token,
    )?;
    let bad = Input::Undecodable;
    let mut inputs = Vec::new();
    for (topic, s) in packets.iter().enumerate() {
        inputs.push(runner::input_or(s, bad.clone(), move |packet| {
            Input::Packet { topic, packet }
        }));
    }
    for (c, s) in controls.iter().enumerate() {
        inputs.push(runner::input_or(s, bad.clone(), move |sequence| {
            Input::Sequence {
                topic: c + 1,
                sequence,
            }
        }));
    }
    inputs.push(runner::input_or(&done, bad, |d| Input::StepDone {
        node: d.node,
        step: d.step,
        sent: d.sent,
    }));
    inputs.push(runner::input_or(&ready, Input::Wake, |d| Input::Ready {
        node: d.node,
    }));
    if let Some(clock) = &clock {
        let sample_ns = host.sample_ns;
        inputs.push(runner::input_or(clock, Input::Wake, move |c| {
            Input::Clock {
                step: step_of(&c.clock, sample_ns),
            }
        }));
    }
    let relay = Relay::new(sc, config(&setup), wall_ns());
    let inputs = futures::stream::select_all(inputs);
    runner::run(host, relay, wiring, inputs, stop).await
}
