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
//! into messages.

use std::time::Duration;

use ftc_msgs::builtin_interfaces::Time;
use ftc_msgs::ftc_msgs::{
    ControlDelivery, ControlSequence, LinkStats, LinkStatsArray, PacketDelivery, StepDone,
    TriggerPacket,
};
use ftc_msgs::rosgraph_msgs::Clock;
use ftc_params::{agent_namespace, ParamValue};
use ftc_rosnode::bus::{Pub, Sub};
use ftc_rosnode::host::as_f64;
use ftc_rosnode::run::{linger, stopped, NodeFuture};
use ftc_rosnode::setup::{Mode, NodeSetup};
use ftc_rosnode::time::{step_of, wall_ns, Schedule};
use ftc_rosnode::topics::{self, QosClass};
use ftc_rosnode::NodeHost;
use futures::stream::{select_all, LocalBoxStream};
use futures::StreamExt;
use ros2_client::{Context, ParameterValue};
use tokio::sync::watch;

use crate::relay::{self, Config, Input, Output, Pace, Relay};

pub use crate::relay::{COLLECTOR_WINDOW, SETTABLE};

type Machine = Relay<TriggerPacket, ControlSequence>;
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
        let start_ns = setup.start_time_ns.unwrap_or_else(wall_ns);
        let period_ns = Schedule::new(start_ns, setup.period_ms).period_ns;
        Pace::Realtime {
            start_ns,
            period_ns,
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

/// The relay's subscriptions.
struct Inputs {
    packets: Vec<Sub<TriggerPacket>>,
    controls: Vec<Sub<ControlSequence>>,
    done: Sub<StepDone>,
    ready: Sub<StepDone>,
    clock: Option<Sub<Clock>>,
}

impl Inputs {
    fn new(host: &mut NodeHost, agents: usize, use_sim_time: bool) -> Result<Inputs, String> {
        let mut packets = Vec::new();
        let mut controls = Vec::new();
        for j in 0..agents {
            let ns = agent_namespace(j);
            let name = format!("{ns}/{}", topics::PACKET);
            packets.push(host.subscription(&name, QosClass::Step)?);
            if j > 0 {
                let name = format!("{ns}/{}", topics::CONTROL);
                controls.push(host.subscription(&name, QosClass::Step)?);
            }
        }
        Ok(Inputs {
            packets,
            controls,
            done: host.subscription(topics::STEP_DONE, QosClass::Step)?,
            ready: host.subscription(topics::READY, QosClass::Step)?,
            clock: match use_sim_time {
                true => Some(host.subscription(topics::CLOCK, QosClass::Clock)?),
                false => None,
            },
        })
    }

    /// Every sample as an input of the machine, in one stream.
    fn stream(&self, sample_ns: u64) -> LocalBoxStream<'_, RelayInput> {
        let mut all: Vec<LocalBoxStream<'_, RelayInput>> = Vec::new();
        for (topic, s) in self.packets.iter().enumerate() {
            all.push(
                s.stream()
                    .map(move |r| match r {
                        Ok((packet, _)) => Input::Packet { topic, packet },
                        Err(_) => Input::Undecodable,
                    })
                    .boxed_local(),
            );
        }
        for (c, s) in self.controls.iter().enumerate() {
            all.push(
                s.stream()
                    .map(move |r| match r {
                        Ok((sequence, _)) => Input::Sequence {
                            topic: c + 1,
                            sequence,
                        },
                        Err(_) => Input::Undecodable,
                    })
                    .boxed_local(),
            );
        }
        all.push(
            self.done
                .stream()
                .map(|r| match r {
                    Ok((d, _)) => Input::StepDone {
                        node: d.node,
                        step: d.step,
                        sent: d.sent,
                    },
                    Err(_) => Input::Undecodable,
                })
                .boxed_local(),
        );
        // Undecodable READY and /clock samples are not counted.
        all.push(
            self.ready
                .stream()
                .map(|r| r.map_or(Input::Wake, |(d, _)| Input::Ready { node: d.node }))
                .boxed_local(),
        );
        if let Some(clock) = &self.clock {
            all.push(
                clock
                    .stream()
                    .map(move |r| {
                        r.map_or(Input::Wake, |(c, _)| Input::Clock {
                            step: step_of(&c.clock, sample_ns),
                        })
                    })
                    .boxed_local(),
            );
        }
        select_all(all).boxed_local()
    }
}

/// The relay's publishers.
struct Outputs {
    packets: Vec<Pub<PacketDelivery>>,
    control: Vec<Pub<ControlDelivery>>,
    stats: Pub<LinkStatsArray>,
    closed: Pub<StepDone>,
    clock: Option<Pub<Clock>>,
}

impl Outputs {
    fn new(host: &mut NodeHost, followers: usize, use_sim_time: bool) -> Result<Outputs, String> {
        let mut packets = Vec::new();
        let mut control = Vec::new();
        for i in 1..=followers {
            let ns = agent_namespace(i);
            let name = format!("{ns}/{}", topics::PACKETS_IN);
            packets.push(host.publisher(&name, QosClass::Deliveries)?);
            let name = format!("{ns}/{}", topics::CONTROL_IN);
            control.push(host.publisher(&name, QosClass::Deliveries)?);
        }
        Ok(Outputs {
            packets,
            control,
            stats: host.publisher(topics::LINK_STATS, QosClass::Step)?,
            closed: host.publisher(topics::STEP_CLOSED, QosClass::Step)?,
            clock: match use_sim_time {
                true => None,
                false => Some(host.publisher(topics::CLOCK, QosClass::Clock)?),
            },
        })
    }
}

/// The node: the machine, its publishers, and what it sent last.
struct Shell {
    host: NodeHost,
    relay: Machine,
    outs: Outputs,
    /// The last deliveries, sent again if the graph stalls (a sample lost
    /// while a peer restarted); receivers drop the copies.
    last: Vec<(PacketDelivery, ControlDelivery)>,
}

impl Shell {
    fn handle(&mut self, input: RelayInput) {
        for o in self.relay.handle(input, wall_ns()) {
            self.publish(o);
        }
    }

    fn publish(&mut self, o: RelayOutput) {
        match o {
            Output::Clock(k) => {
                if let Some(p) = &self.outs.clock {
                    let clock = Time::of_step(k, self.host.sample_ns);
                    self.host.publish(p, Clock { clock });
                }
            }
            Output::Deliver { step, deliveries } => self.deliver(step, deliveries),
            Output::Forward { receiver, packet } => {
                let m = PacketDelivery {
                    header: packet.header.clone(),
                    step: packet.stamp_step,
                    receiver: receiver as u32,
                    packets: vec![packet],
                };
                self.host.publish(&self.outs.packets[receiver - 1], m);
            }
            Output::LinkStats { step } => self.link_stats(step),
            Output::StepClosed { step } => {
                let m = StepDone {
                    header: self.host.header(step),
                    node: self.host.fqn().to_string(),
                    step,
                    sent: 0,
                };
                self.host.publish(&self.outs.closed, m);
            }
            Output::Republish => {
                for (i, (p, c)) in self.last.iter().enumerate() {
                    self.host.publish(&self.outs.packets[i], p.clone());
                    self.host.publish(&self.outs.control[i], c.clone());
                }
            }
        }
    }

    /// One delivery per receiver and channel. Agents first: their step is
    /// the longer path to the step's end (agent, observer, relay);
    /// controllers answer the relay directly.
    fn deliver(
        &mut self,
        k: u64,
        deliveries: Vec<relay::Delivery<TriggerPacket, ControlSequence>>,
    ) {
        let header = self.host.header(k);
        self.last = deliveries
            .into_iter()
            .map(|d| {
                let receiver = d.receiver as u32;
                let p = PacketDelivery {
                    header: header.clone(),
                    step: k,
                    receiver,
                    packets: d.packets,
                };
                let c = ControlDelivery {
                    header: header.clone(),
                    step: k,
                    receiver,
                    sequences: d.sequences,
                };
                (p, c)
            })
            .collect();
        for (i, (_, c)) in self.last.iter().enumerate() {
            self.host.publish(&self.outs.control[i], c.clone());
        }
        for (i, (p, _)) in self.last.iter().enumerate() {
            self.host.publish(&self.outs.packets[i], p.clone());
        }
    }

    fn link_stats(&mut self, step: u64) {
        let links = self
            .relay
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
            header: self.host.header(step),
            step,
            links,
        };
        self.host.publish(&self.outs.stats, m);
    }

    /// A loss parameter set at run time (already validated).
    fn on_param(&mut self, name: &str, value: &ParameterValue) {
        let input = match as_f64(value) {
            Some(p) => {
                self.host
                    .log(log::Level::Info, &format!("{name} set to {p}"));
                let channel = relay::loss_channel(name);
                Input::SetLoss { channel, p }
            }
            None => Input::Wake,
        };
        self.handle(input);
    }

    /// The machine's counters into the host's, for /diagnostics (the host
    /// counts what it published itself).
    fn sync_counters(&mut self) {
        let c = self.relay.counters();
        for (key, n) in c.by_key() {
            let had = self.host.counters.get(key);
            if n > had {
                self.host.counters.add(key, n - had);
            }
        }
        self.host.counters.last_step = c.last_step;
    }

    /// The diagnostics period.
    fn tick(&mut self) {
        self.sync_counters();
        self.host.tick();
        self.handle(Input::Tick);
        let waiting = self.relay.waiting_for();
        if !waiting.is_empty() {
            log::debug!("step {} waits for {waiting:?}", self.relay.closed());
        }
    }

    /// When the machine wants to be woken without an input.
    fn wake_at(&self) -> tokio::time::Instant {
        let now = tokio::time::Instant::now();
        match self.relay.next_wakeup() {
            Some(t) => now + Duration::from_nanos(t.saturating_sub(wall_ns())),
            None => now + Duration::from_secs(3600),
        }
    }
}

async fn run_relay(
    ctx: Context,
    setup: NodeSetup,
    mut stop: watch::Receiver<bool>,
) -> Result<(), String> {
    let sc = setup.scenario.clone();
    let mut host = NodeHost::new(&ctx, &setup, SETTABLE, validate_param)?;
    let inputs = Inputs::new(&mut host, sc.dims.agents(), setup.use_sim_time)?;
    let outs = Outputs::new(&mut host, sc.dims.followers, setup.use_sim_time)?;
    let relay = Relay::new(&sc, config(&setup), wall_ns());
    let mut stream = inputs.stream(host.sample_ns);
    let mut diag = tokio::time::interval(Duration::from_millis(1000));
    host.ready();
    let mut shell = Shell {
        host,
        relay,
        outs,
        last: Vec::new(),
    };
    shell.handle(Input::Wake);
    while !shell.relay.finished() {
        let wake = shell.wake_at();
        tokio::select! {
            Some(input) = stream.next() => shell.handle(input),
            Some((name, value)) = shell.host.next_param() => shell.on_param(&name, &value),
            _ = diag.tick() => shell.tick(),
            _ = tokio::time::sleep_until(wake) => shell.handle(Input::Wake),
            _ = stopped(&mut stop) => break,
        }
    }
    shell.link_stats(shell.relay.closed().saturating_sub(1));
    shell.sync_counters();
    shell.host.publish_diagnostics();
    linger(&mut stop).await;
    Ok(())
}
