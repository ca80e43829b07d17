//! The delay-injecting relay as a ROS 2 node (`/netsim`), for both
//! channels: every trigger packet (`/<agent>/packet`) and every control
//! sequence (`/follower_i/control`) crosses it, and each link's seeded
//! model decides its fate. Out: `/follower_i/packets_in`,
//! `/follower_i/control_in` (one delivery per receiver per step, empty or
//! not), `/netsim/link_stats`, `/ftc/step_done`, `/diagnostics`.
//!
//! Lockstep: on /clock = k it hands over what is due at k, then closes step
//! k once every observer and controller has reported step k done and every
//! packet they announced has arrived. Realtime: it hands over at the start
//! of each period; a packet that arrives after its due step goes out at the
//! next one and counts as late. Settable at run time: network.loss,
//! network.sensor.loss, network.actuator.loss (Bernoulli).

use std::collections::{BTreeMap, BTreeSet, HashMap};

use ftc_msgs::ftc_msgs::{
    ControlDelivery, ControlSequence, LinkStats, LinkStatsArray, PacketDelivery, StepDone,
    TriggerPacket,
};
use ftc_msgs::rosgraph_msgs::Clock;
use ftc_params::{agent_namespace, LossModel, Scenario};
use ftc_rosnode::host::as_f64;
use ftc_rosnode::run::{linger, stopped, NodeFuture};
use ftc_rosnode::setup::{Mode, NodeSetup};
use ftc_rosnode::time::{step_of, Schedule};
use ftc_rosnode::topics::{self, QosClass};
use ftc_rosnode::validate::{self, Reject};
use ftc_rosnode::NodeHost;
use futures::stream::select_all;
use futures::StreamExt;
use ros2_client::{Context, ParameterValue};
use tokio::sync::watch;

use crate::{Channel, Link};

/// Lockstep: how many steps the collector may be behind the step handed over.
pub const COLLECTOR_WINDOW: u64 = 32;

pub const SETTABLE: &[&str] = &[
    "network.loss",
    "network.sensor.loss",
    "network.actuator.loss",
];

pub fn validate_param(name: &str, v: &ParameterValue) -> Result<(), String> {
    match as_f64(v) {
        Some(p) if (0.0..=1.0).contains(&p) => Ok(()),
        Some(p) => Err(format!("{name} = {p} is not a probability in [0, 1]")),
        None => Err(format!("{name} must be a number in [0, 1]")),
    }
}

/// The relay's state, apart from DDS.
pub struct Relay {
    pub sensor_links: Vec<Link>,
    pub actuator_links: Vec<Link>,
    /// Sensor links leaving each agent.
    out: Vec<Vec<usize>>,
    pub late: HashMap<(Channel, usize, usize), u64>,
    pub delivered: HashMap<(Channel, usize, usize), u64>,
    sensor_due: BTreeMap<u64, Vec<(usize, TriggerPacket)>>,
    actuator_due: BTreeMap<u64, Vec<ControlSequence>>,
    /// Steps 0..delivered_upto have been handed over.
    pub delivered_upto: u64,
}

impl Relay {
    pub fn new(sc: &Scenario) -> Relay {
        let tau_bar = sc.network.tau_bar;
        let seed = sc.network.seed;
        let subs = sc.subscriber_lists();
        let mut sensor_links = Vec::new();
        let mut out = vec![Vec::new(); sc.dims.agents()];
        for (j, list) in subs.iter().enumerate() {
            for &i in list {
                out[j].push(sensor_links.len());
                sensor_links.push(Link::new(
                    Channel::Sensor,
                    j,
                    i,
                    &sc.network.sensor,
                    tau_bar,
                    seed,
                ));
            }
        }
        let actuator_links = (1..sc.dims.agents())
            .map(|i| Link::new(Channel::Actuator, i, i, &sc.network.actuator, tau_bar, seed))
            .collect();
        Relay {
            sensor_links,
            actuator_links,
            out,
            late: HashMap::new(),
            delivered: HashMap::new(),
            sensor_due: BTreeMap::new(),
            actuator_due: BTreeMap::new(),
            delivered_upto: 0,
        }
    }

    fn due_step(&mut self, ch: Channel, from: usize, to: usize, stamp: u64, delay: u32) -> u64 {
        let due = stamp + delay as u64;
        if due < self.delivered_upto {
            *self.late.entry((ch, from, to)).or_insert(0) += 1;
            self.delivered_upto
        } else {
            due
        }
    }

    /// A trigger packet from agent j enters the network.
    pub fn packet(&mut self, p: TriggerPacket) {
        let j = p.agent as usize;
        for li in self.out[j].clone() {
            let fate = self.sensor_links[li].transmit();
            let to = self.sensor_links[li].to;
            for d in fate.delays() {
                let due = self.due_step(Channel::Sensor, j, to, p.stamp_step, d);
                self.sensor_due
                    .entry(due)
                    .or_default()
                    .push((to, p.clone()));
            }
        }
    }

    /// A control sequence for follower i enters the network.
    pub fn sequence(&mut self, s: ControlSequence) {
        let i = s.agent as usize;
        let fate = self.actuator_links[i - 1].transmit();
        for d in fate.delays() {
            let due = self.due_step(Channel::Actuator, i, i, s.generation_step, d);
            self.actuator_due.entry(due).or_default().push(s.clone());
        }
    }

    /// Everything due at step k, per receiver, in the canonical order
    /// (stamp, then sender) the reference simulation hands it over in.
    pub fn take_due(
        &mut self,
        k: u64,
        followers: usize,
    ) -> (Vec<Vec<TriggerPacket>>, Vec<Vec<ControlSequence>>) {
        let mut pk: Vec<Vec<TriggerPacket>> = vec![Vec::new(); followers + 1];
        let mut cs: Vec<Vec<ControlSequence>> = vec![Vec::new(); followers + 1];
        let due_s: Vec<u64> = self.sensor_due.range(..=k).map(|(s, _)| *s).collect();
        for s in due_s {
            for (to, p) in self.sensor_due.remove(&s).unwrap_or_default() {
                *self
                    .delivered
                    .entry((Channel::Sensor, p.agent as usize, to))
                    .or_insert(0) += 1;
                pk[to].push(p);
            }
        }
        let due_a: Vec<u64> = self.actuator_due.range(..=k).map(|(s, _)| *s).collect();
        for s in due_a {
            for q in self.actuator_due.remove(&s).unwrap_or_default() {
                let i = q.agent as usize;
                *self.delivered.entry((Channel::Actuator, i, i)).or_insert(0) += 1;
                cs[i].push(q);
            }
        }
        for v in &mut pk {
            v.sort_by_key(|p| (p.stamp_step, p.agent));
        }
        for v in &mut cs {
            v.sort_by_key(|q| q.generation_step);
        }
        self.delivered_upto = k + 1;
        (pk, cs)
    }

    pub fn stats(&self) -> Vec<LinkStats> {
        self.sensor_links
            .iter()
            .chain(&self.actuator_links)
            .map(|l| {
                let key = (l.channel, l.from, l.to);
                LinkStats {
                    channel: l.channel.name().to_string(),
                    from_agent: l.from as u32,
                    to_agent: l.to as u32,
                    sent: l.stats.sent,
                    dropped: l.stats.dropped,
                    duplicated: l.stats.duplicated,
                    reordered: l.stats.reordered,
                    delivered: self.delivered.get(&key).copied().unwrap_or(0),
                    late: self.late.get(&key).copied().unwrap_or(0),
                    delay_histogram: l.stats.delay_histogram.clone(),
                }
            })
            .collect()
    }

    pub fn set_loss(&mut self, channel: Option<Channel>, p: f64) {
        for l in self
            .sensor_links
            .iter_mut()
            .chain(self.actuator_links.iter_mut())
        {
            if channel.is_none_or(|c| c == l.channel) {
                l.set_loss(LossModel::Bernoulli(p));
            }
        }
    }
}

pub fn run(ctx: Context, setup: NodeSetup, stop: watch::Receiver<bool>) -> NodeFuture {
    Box::pin(run_relay(ctx, setup, stop))
}

struct Outs {
    packets: Vec<ftc_rosnode::bus::Pub<PacketDelivery>>,
    control: Vec<ftc_rosnode::bus::Pub<ControlDelivery>>,
}

/// Hands over everything due at step k (one delivery per receiver per
/// channel), and returns what was sent.
fn deliver(
    host: &mut NodeHost,
    relay: &mut Relay,
    outs: &Outs,
    k: u64,
    followers: usize,
) -> Vec<(PacketDelivery, ControlDelivery)> {
    let (pk, cs) = relay.take_due(k, followers);
    let mut sent = Vec::with_capacity(followers);
    for (i, (packets, sequences)) in pk.into_iter().zip(cs).enumerate().skip(1) {
        let header = host.header(k);
        let p = PacketDelivery {
            header: header.clone(),
            step: k,
            receiver: i as u32,
            packets,
        };
        let c = ControlDelivery {
            header,
            step: k,
            receiver: i as u32,
            sequences,
        };
        sent.push((p, c));
    }
    // Agents first: their step is the longer path to the step's end
    // (agent, observer, relay); controllers answer the relay directly.
    for (i, (_, c)) in sent.iter().enumerate() {
        host.publish(&outs.control[i], c.clone());
    }
    for (i, (p, _)) in sent.iter().enumerate() {
        host.publish(&outs.packets[i], p.clone());
    }
    sent
}

async fn run_relay(
    ctx: Context,
    setup: NodeSetup,
    mut stop: watch::Receiver<bool>,
) -> Result<(), String> {
    let sc = setup.scenario.clone();
    let dims = sc.dims;
    let nf = dims.followers;
    let mut host = NodeHost::new(&ctx, &setup, SETTABLE, validate_param)?;
    let mut packet_subs = Vec::new();
    for j in 0..dims.agents() {
        packet_subs.push(host.subscription::<TriggerPacket>(
            &format!("{}/{}", agent_namespace(j), topics::PACKET),
            QosClass::Step,
        )?);
    }
    let mut control_subs = Vec::new();
    let mut outs = Outs {
        packets: Vec::new(),
        control: Vec::new(),
    };
    for i in 1..=nf {
        let ns = agent_namespace(i);
        control_subs.push(host.subscription::<ControlSequence>(
            &format!("{ns}/{}", topics::CONTROL),
            QosClass::Step,
        )?);
        outs.packets.push(host.publisher::<PacketDelivery>(
            &format!("{ns}/{}", topics::PACKETS_IN),
            QosClass::Deliveries,
        )?);
        outs.control.push(host.publisher::<ControlDelivery>(
            &format!("{ns}/{}", topics::CONTROL_IN),
            QosClass::Deliveries,
        )?);
    }
    let stats_pub = host.publisher::<LinkStatsArray>(topics::LINK_STATS, QosClass::Step)?;
    let closed_pub = host.publisher::<StepDone>(topics::STEP_CLOSED, QosClass::Step)?;
    let realtime = setup.mode == Mode::Realtime;
    // The relay is the step clock: in lockstep it advances /clock when every
    // node has finished the step; in realtime it publishes /clock each
    // period. With use_sim_time it follows someone else's /clock instead.
    let clock_sub = if setup.use_sim_time {
        Some(host.subscription::<Clock>(topics::CLOCK, QosClass::Clock)?)
    } else {
        None
    };
    let clock_pub = if setup.use_sim_time {
        None
    } else {
        Some(host.publisher::<Clock>(topics::CLOCK, QosClass::Clock)?)
    };
    let ready_sub = host.subscription::<StepDone>(topics::READY, QosClass::Step)?;
    // Lockstep starts when every node of the graph is up.
    let mut waiting: BTreeSet<String> = BTreeSet::new();
    for j in 0..dims.agents() {
        let ns = agent_namespace(j);
        waiting.insert(format!("{ns}/agent"));
        waiting.insert(format!("{ns}/observer"));
        if j > 0 {
            waiting.insert(format!("{ns}/controller"));
        }
    }
    if let Some(ftc_params::ParamValue::StringArray(extra)) = setup.params.get("expected_nodes") {
        waiting.extend(extra.iter().cloned());
    }
    let done_sub = host.subscription::<StepDone>(topics::STEP_DONE, QosClass::Step)?;
    // Lockstep flow control: a collector (the launcher) that reports on
    // /ftc/step_done the steps whose rows it has; step k is not handed over
    // until it has every row up to k - COLLECTOR_WINDOW, so the writers'
    // history (64 samples) still holds whatever it has not received.
    let collector = match setup.params.get("collector") {
        Some(ftc_params::ParamValue::String(c)) if !c.is_empty() => Some(c.clone()),
        _ => None,
    };
    let mut collected: Option<u64> = None;

    let mut relay = Relay::new(&sc);
    let observers: Vec<String> = (0..dims.agents())
        .map(|j| format!("{}/observer", agent_namespace(j)))
        .collect();
    let controllers: Vec<String> = (1..=nf)
        .map(|i| format!("{}/controller", agent_namespace(i)))
        .collect();
    // Lockstep bookkeeping: per step, what each sender announced and what arrived.
    let mut announced: BTreeMap<u64, HashMap<String, u32>> = BTreeMap::new();
    let mut arrived: BTreeMap<u64, HashMap<String, u32>> = BTreeMap::new();
    let mut seen: BTreeSet<(u64, u32, bool)> = BTreeSet::new();
    let schedule = Schedule::new(
        setup
            .start_time_ns
            .unwrap_or_else(ftc_rosnode::time::wall_ns),
        setup.period_ms,
    );
    let mut clock_step: Option<u64> = None;
    let mut closed: u64 = 0; // steps 0..closed are closed
                             // The last deliveries, sent again if the graph stalls (a sample lost
                             // while a peer restarted); receivers drop the copies.
    let mut last_delivered: Vec<(PacketDelivery, ControlDelivery)> = Vec::new();
    let mut progress_mark = (u64::MAX, u64::MAX);
    // Respawned: continue after the last step closed before. The links
    // start their random streams afresh and packets that were in flight
    // are lost (docs/model.md, "Restarts").
    let resumed = setup.resume_step();
    // Realtime: a relay that starts after step 0 (respawned) starts at the
    // step the wall clock is in.
    if realtime && !setup.use_sim_time && resumed.is_none() {
        if let Some(c) = schedule.current() {
            closed = c;
            relay.delivered_upto = c;
        }
    }
    if let Some(c) = resumed {
        closed = c + 1;
        relay.delivered_upto = c + 1;
        waiting.clear();
    }

    let packets = select_all(
        packet_subs
            .iter()
            .enumerate()
            .map(|(j, s)| s.stream().map(move |r| (j, r)).boxed_local()),
    );
    futures::pin_mut!(packets);
    let controls = select_all(
        control_subs
            .iter()
            .enumerate()
            .map(|(c, s)| s.stream().map(move |r| (c + 1, r)).boxed_local()),
    );
    futures::pin_mut!(controls);
    let clock_stream = match &clock_sub {
        Some(s) => s.stream().left_stream(),
        None => futures::stream::pending().right_stream(),
    };
    futures::pin_mut!(clock_stream);
    let done_stream = done_sub.stream();
    futures::pin_mut!(done_stream);
    let ready_stream = ready_sub.stream();
    futures::pin_mut!(ready_stream);
    let mut diag = tokio::time::interval(std::time::Duration::from_millis(1000));
    host.ready();

    // Benchmark mode: forward every packet at once, no link model, no clock.
    let passthrough = matches!(
        setup.params.get("passthrough"),
        Some(ftc_params::ParamValue::Bool(true))
    );
    let subscribers = sc.subscriber_lists();
    let steps = sc.steps;
    let mut closed_msgs: Vec<StepDone> = Vec::new();
    loop {
        // Hand over what is due, and close steps, as far as possible.
        loop {
            let mut progressed = false;
            if relay.delivered_upto < steps {
                let k = relay.delivered_upto;
                let can = if passthrough {
                    false
                } else if setup.use_sim_time {
                    clock_step.is_some_and(|c| c >= k) && (realtime || closed == k)
                } else if realtime {
                    schedule.current().is_some_and(|c| c >= k)
                } else {
                    waiting.is_empty()
                        && closed == k
                        && (collector.is_none()
                            || k < COLLECTOR_WINDOW
                            || collected.is_some_and(|c| c + COLLECTOR_WINDOW >= k))
                };
                if can {
                    if realtime && !setup.use_sim_time && schedule.current().is_some_and(|c| c > k)
                    {
                        host.counters.inc("deadline_misses");
                    }
                    if let Some(p) = &clock_pub {
                        host.publish(
                            p,
                            Clock {
                                clock: ftc_msgs::builtin_interfaces::Time::of_step(
                                    k,
                                    host.sample_ns,
                                ),
                            },
                        );
                    }
                    last_delivered = deliver(&mut host, &mut relay, &outs, k, nf);
                    progressed = true;
                }
            }
            if closed < relay.delivered_upto {
                let k = closed;
                let complete = realtime || {
                    let ann = announced.get(&k);
                    let arr = arrived.get(&k);
                    observers.iter().chain(&controllers).all(|n| {
                        ann.and_then(|a| a.get(n))
                            .is_some_and(|&s| arr.and_then(|a| a.get(n)).copied().unwrap_or(0) >= s)
                    })
                };
                if complete {
                    announced.remove(&k);
                    arrived.remove(&k);
                    if !realtime {
                        let m = StepDone {
                            header: host.header(k),
                            node: host.fqn().to_string(),
                            step: k,
                            sent: 0,
                        };
                        closed_msgs.push(m);
                    }
                    host.counters.last_step = Some(k);
                    closed += 1;
                    progressed = true;
                    if closed.is_multiple_of(100) || closed == steps {
                        let m = LinkStatsArray {
                            header: host.header(k),
                            step: k,
                            links: relay.stats(),
                        };
                        host.publish(&stats_pub, m);
                    }
                }
            }
            if !progressed {
                break;
            }
        }
        // After the next step's deliveries: the launcher's collector reads
        // these, no node of the step waits for them.
        for m in closed_msgs.drain(..) {
            host.publish(&closed_pub, m);
        }
        if closed >= steps {
            break;
        }
        let wake = if realtime && !setup.use_sim_time {
            schedule.at(relay.delivered_upto, 0.0)
        } else {
            tokio::time::Instant::now() + std::time::Duration::from_secs(3600)
        };
        tokio::select! {
            Some((j, r)) = packets.next() => match r {
                Ok((p, _)) if passthrough => {
                    for &to in &subscribers[j] {
                        let m = PacketDelivery { header: p.header.clone(), step: p.stamp_step, receiver: to as u32, packets: vec![p.clone()] };
                        host.publish(&outs.packets[to - 1], m);
                    }
                }
                Ok((p, _)) => {
                    host.counters.inc("messages_in");
                    let check = if p.agent as usize != j { Err(Reject::UnknownAgent) } else {
                        validate::vector(&p.x_hat, dims.n)
                            .and_then(|_| validate::vector(&p.f_a_hat, dims.qa))
                            .and_then(|_| validate::vector(&p.u, dims.m))
                            .and_then(|_| validate::step(p.stamp_step, closed))
                            .and(validate::refuse(!realtime && p.stamp_step < closed, Reject::Stale))
                            .and(validate::refuse(seen.contains(&(p.stamp_step, p.agent, false)), Reject::Duplicate))
                    };
                    match check {
                        Ok(()) => {
                            seen.insert((p.stamp_step, p.agent, false));
                            *arrived.entry(p.stamp_step).or_default().entry(observers[j].clone()).or_insert(0) += 1;
                            relay.packet(p);
                        }
                        Err(Reject::Stale) if resumed.is_some() => host.counters.inc("replayed_ignored"),
                        Err(r) => host.counters.reject(r.reason()),
                    }
                }
                Err(_) => host.counters.reject("undecodable"),
            },
            Some((i, r)) = controls.next() => match r {
                Ok((s, _)) => {
                    host.counters.inc("messages_in");
                    let check = if s.agent as usize != i { Err(Reject::UnknownAgent) }
                        else if s.m as usize != dims.m || s.horizon != sc.network.tau_bar || s.u.len() != (s.horizon as usize + 1) * dims.m { Err(Reject::WrongLength) }
                        else if s.u.iter().any(|x| !x.is_finite()) { Err(Reject::NotFinite) }
                        else if let Err(r) = validate::step(s.generation_step, closed) { Err(r) }
                        else if !realtime && s.generation_step < closed { Err(Reject::Stale) }
                        else if seen.contains(&(s.generation_step, s.agent, true)) { Err(Reject::Duplicate) }
                        else { Ok(()) };
                    match check {
                        Ok(()) => {
                            seen.insert((s.generation_step, s.agent, true));
                            *arrived.entry(s.generation_step).or_default().entry(controllers[i - 1].clone()).or_insert(0) += 1;
                            relay.sequence(s);
                        }
                        Err(Reject::Stale) if resumed.is_some() => host.counters.inc("replayed_ignored"),
                        Err(r) => host.counters.reject(r.reason()),
                    }
                }
                Err(_) => host.counters.reject("undecodable"),
            },
            Some(r) = done_stream.next() => match r {
                Ok((d, _)) => {
                    let known = observers.contains(&d.node) || controllers.contains(&d.node);
                    let collector_msg = collector.as_deref() == Some(d.node.as_str());
                    if !known && !collector_msg {
                        host.counters.reject(Reject::UnknownAgent.reason());
                    } else if let Err(r) = validate::step(d.step, closed) {
                        host.counters.reject(r.reason());
                    } else if collector_msg {
                        collected = Some(collected.map_or(d.step, |c| c.max(d.step)));
                        log::debug!("collector has every row up to step {}", d.step);
                    } else if d.step >= closed {
                        announced.entry(d.step).or_default().insert(d.node, d.sent);
                    }
                }
                Err(_) => host.counters.reject("undecodable"),
            },
            Some(r) = ready_stream.next() => if let Ok((d, _)) = r {
                waiting.remove(&d.node);
            },
            Some(r) = clock_stream.next() => if let Ok((c, _)) = r {
                let k = step_of(&c.clock, host.sample_ns);
                clock_step = Some(clock_step.map_or(k, |s| s.max(k)));
            },
            Some((name, value)) = host.next_param() => {
                if let Some(p) = as_f64(&value) {
                    let ch = match name.as_str() {
                        "network.sensor.loss" => Some(Channel::Sensor),
                        "network.actuator.loss" => Some(Channel::Actuator),
                        _ => None,
                    };
                    relay.set_loss(ch, p);
                    host.log(log::Level::Info, &format!("{name} set to {p}"));
                }
            },
            _ = diag.tick() => {
                host.tick();
                if progress_mark == (closed, relay.delivered_upto) && !realtime {
                    for (i, (p, c)) in last_delivered.iter().enumerate() {
                        host.publish(&outs.packets[i], p.clone());
                        host.publish(&outs.control[i], c.clone());
                    }
                    if !last_delivered.is_empty() {
                        host.counters.inc("republished");
                    }
                }
                progress_mark = (closed, relay.delivered_upto);
                if !realtime && closed < relay.delivered_upto {
                    let ann = announced.get(&closed);
                    let arr = arrived.get(&closed);
                    let missing: Vec<String> = observers.iter().chain(&controllers).filter_map(|n| {
                        let a = ann.and_then(|a| a.get(n)).copied();
                        let r = arr.and_then(|a| a.get(n)).copied().unwrap_or(0);
                        match a {
                            None => Some(format!("{n}: no step-done")),
                            Some(s) if r < s => Some(format!("{n}: {r} of {s} messages")),
                            _ => None,
                        }
                    }).collect();
                    if !missing.is_empty() {
                        log::debug!("step {closed} waits for {missing:?}");
                    }
                }
            },
            _ = tokio::time::sleep_until(wake) => {},
            _ = stopped(&mut stop) => break,
        }
        // Forget duplicate guards far in the past (ordered by step: a split,
        // not a scan of the whole set on every event).
        if closed > 256 {
            let horizon = closed - 256;
            if seen.first().is_some_and(|&(s, _, _)| s < horizon) {
                seen = seen.split_off(&(horizon, 0, false));
            }
        }
    }
    let last = closed.saturating_sub(1);
    let m = LinkStatsArray {
        header: host.header(last),
        step: last,
        links: relay.stats(),
    };
    host.publish(&stats_pub, m);
    host.publish_diagnostics();
    linger(&mut stop).await;
    Ok(())
}
