//! The agent as a ROS 2 node (`/leader/agent`, `/follower_i/agent`): moves
//! messages in and out of the core (plant, faults, delay compensator).
//!
//! In: `control_in` (ftc_msgs/ControlDelivery, followers: the sequences the
//! relay hands over at step k), `fault_inject` (ftc_msgs/FaultCommand),
//! `/clock`. Out: `output` (y(k), u(k)), `state` (ground truth),
//! `/ftc/step_done`, `/diagnostics`.
//!
//! Lockstep: a follower runs step k when the relay's delivery of step k has
//! arrived; the leader when /clock reaches k. Realtime: every agent runs
//! step k at start + (k + 0.5) periods, with what has arrived.

use std::collections::BTreeMap;

use ftc_msgs::ftc_msgs::{AgentOutput, AgentState, ControlDelivery, FaultCommand};
use ftc_msgs::rosgraph_msgs::Clock;
use ftc_params::model::load;
use ftc_params::{Fault, FaultKind, FaultShape, Model, Vect};
use ftc_rosnode::run::{linger, stopped};
use ftc_rosnode::setup::{Mode, NodeSetup};
use ftc_rosnode::time::{step_of, Schedule};
use ftc_rosnode::topics::{self, QosClass};
use ftc_rosnode::validate::{self, Reject};
use ftc_rosnode::NodeHost;
use futures::StreamExt;
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim};
use ros2_client::Context;
use tokio::sync::watch;

use crate::{DelayCompensator, FaultSet, Offer, Plant};

/// Realtime: a follower runs step k as soon as the relay's delivery of
/// step k has arrived, and at the latest this far (in periods) after the
/// step starts (a delivery later than that is applied at the next step).
/// The leader, which gets no delivery, runs at the start of the step.
pub const AGENT_PHASE: f64 = 0.5;

/// What is wrong with a control sequence delivered to agent `i` for step
/// `step`, if anything: another agent's, the wrong length for the horizon
/// and input size, a number that is not finite, a generation far ahead.
fn sequence_fault(
    s: &ftc_msgs::ftc_msgs::ControlSequence,
    i: usize,
    tau_bar: usize,
    m: usize,
    step: u64,
) -> Option<Reject> {
    if s.agent as usize != i {
        Some(Reject::UnknownAgent)
    } else if s.u.len() != (tau_bar + 1) * m || s.horizon as usize != tau_bar || s.m as usize != m {
        Some(Reject::WrongLength)
    } else if s.u.iter().any(|x| !x.is_finite()) {
        Some(Reject::NotFinite)
    } else {
        validate::step(s.generation_step, step.saturating_add(1)).err()
    }
}

ftc_rosnode::dim_node!(
    /// Entry point (binary and container).
    pub fn run => run_dim
);

/// A run-time fault command as a fault, checked against the scenario.
pub fn fault_of_command(
    c: &FaultCommand,
    agent: usize,
    next_step: u64,
    dims: &ftc_params::Dims,
) -> Result<Fault, String> {
    if c.agent as usize != agent {
        return Err(format!("agent {} is not this agent ({agent})", c.agent));
    }
    let kind = match c.kind.as_str() {
        "actuator" => FaultKind::Actuator,
        "sensor" => FaultKind::Sensor,
        k => return Err(format!("kind '{k}' is not actuator or sensor")),
    };
    let width = if kind == FaultKind::Actuator {
        dims.qa
    } else {
        dims.qs
    };
    if c.component as usize >= width {
        return Err(format!(
            "component {} is out of range 0..{}",
            c.component, width
        ));
    }
    let shape = FaultShape::parse(&c.shape).ok_or_else(|| {
        format!(
            "shape '{}' is not one of {}",
            c.shape,
            FaultShape::NAMES.join(", ")
        )
    })?;
    for (name, v) in [
        ("amplitude", c.amplitude),
        ("frequency", c.frequency),
        ("phase", c.phase),
        ("offset", c.offset),
        ("duty", c.duty),
        ("tau", c.tau),
    ] {
        if !v.is_finite() {
            return Err(format!("{name} is not finite"));
        }
    }
    let onset = if c.onset < 0 {
        next_step
    } else {
        c.onset as u64
    };
    let end = if c.end < 0 { None } else { Some(c.end as u64) };
    if end.is_some_and(|e| e <= onset) {
        return Err(format!("end {} is not after onset {onset}", c.end));
    }
    if shape == FaultShape::Square && (c.period == 0 || !(0.0..=1.0).contains(&c.duty)) {
        return Err("a square fault needs period >= 1 and duty in [0, 1]".into());
    }
    if shape == FaultShape::Exponential && c.tau <= 0.0 {
        return Err("an exponential fault needs tau > 0".into());
    }
    Ok(Fault {
        name: format!("injected@{onset}"),
        agent,
        kind,
        component: c.component as usize,
        shape,
        onset,
        end,
        amplitude: c.amplitude,
        frequency: c.frequency,
        phase: c.phase,
        offset: c.offset,
        period: c.period.max(1) as u64,
        duty: c.duty,
        tau: if c.tau > 0.0 { c.tau } else { 10.0 },
        seed: 0,
    })
}

async fn run_dim<D: Dim + Copy + 'static>(
    ctx: Context,
    setup: NodeSetup,
    mut stop: watch::Receiver<bool>,
    d: D,
) -> Result<(), String>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    let sc = setup.scenario.clone();
    let dims = sc.dims;
    let i = setup.agent.expect("an agent node has an agent");
    let realtime = setup.mode == Mode::Realtime;
    let model = Model::new(&sc, d);
    let mut host = NodeHost::new(&ctx, &setup, &[], |_, _| Ok(()))?;
    let out_pub = host.publisher::<AgentOutput>(topics::OUTPUT, QosClass::Step)?;
    let state_pub = host.publisher::<AgentState>(topics::STATE, QosClass::Step)?;
    let control_sub = if i > 0 {
        Some(host.subscription::<ControlDelivery>(topics::CONTROL_IN, QosClass::Deliveries)?)
    } else {
        None
    };
    // Lockstep: only the leader steps on /clock (followers step on the
    // relay's deliveries); realtime on /clock only with use_sim_time.
    let wants_clock = if realtime { setup.use_sim_time } else { i == 0 };
    let clock_sub = if wants_clock {
        Some(host.subscription::<Clock>(topics::CLOCK, QosClass::Clock)?)
    } else {
        None
    };
    let fault_sub = host.subscription::<FaultCommand>(topics::FAULT_INJECT, QosClass::Command)?;

    let mut plant = Plant::new(&model, &sc.x0[i], FaultSet::for_agent(&sc, i));
    let mut comp = DelayCompensator::new(&model, sc.control.delay_compensation);
    let mut u = model.zeros();
    let mut seq: Vec<Vect<D>> = (0..=model.tau_bar).map(|_| model.zeros()).collect();
    let mut next: u64 = 0;
    // What was sent for the last step, sent again if the graph stalls (a
    // sample lost while a peer restarted); receivers drop the copy.
    let mut last_sent: Option<(AgentOutput, AgentState)> = None;
    let mut progress_mark = u64::MAX;
    // Respawned: continue after the last step the previous process completed.
    let resumed = setup.resume_step();
    if let Some(s) = resumed {
        load(&mut plant.x, &setup.resume_vec("x")?);
        load(&mut plant.f_a, &setup.resume_vec("f_a")?);
        load(&mut u, &setup.resume_vec("u")?);
        plant.advance(&model, &u);
        next = s + 1;
    }
    let mut pending: BTreeMap<u64, ControlDelivery> = BTreeMap::new();
    let mut clock_step: Option<u64> = None;
    let schedule = Schedule::new(
        setup
            .start_time_ns
            .unwrap_or_else(ftc_rosnode::time::wall_ns),
        setup.period_ms,
    );
    let use_sim_time = setup.use_sim_time;

    let control_stream = match &control_sub {
        Some(s) => s.stream().left_stream(),
        None => futures::stream::pending().right_stream(),
    };
    futures::pin_mut!(control_stream);
    let clock_stream = match &clock_sub {
        Some(s) => s.stream().left_stream(),
        None => futures::stream::pending().right_stream(),
    };
    futures::pin_mut!(clock_stream);
    let fault_stream = fault_sub.stream();
    futures::pin_mut!(fault_stream);
    let mut diag = tokio::time::interval(std::time::Duration::from_millis(1000));
    host.ready();
    host.log(
        log::Level::Info,
        &format!(
            "agent {} up ({} mode)",
            ftc_params::agent_name(i),
            setup.mode.name()
        ),
    );

    while next < sc.steps {
        // Run every step that can run now.
        loop {
            if next >= sc.steps {
                break;
            }
            let due = if realtime {
                if use_sim_time {
                    clock_step.is_some_and(|c| c >= next)
                } else {
                    schedule.current().is_some_and(|c| c >= next)
                        && (i == 0
                            || pending.contains_key(&next)
                            || tokio::time::Instant::now() >= schedule.at(next, AGENT_PHASE))
                }
            } else if i == 0 {
                clock_step.is_some_and(|c| c >= next)
            } else {
                pending.contains_key(&next)
            };
            if !due {
                break;
            }
            if realtime && !use_sim_time && schedule.current().is_some_and(|c| c > next) {
                host.counters.inc("deadline_misses");
                host.log(
                    log::Level::Warn,
                    &format!(
                        "step {next}: deadline missed, ran {:.1} ms after the step's period ended",
                        (tokio::time::Instant::now() - schedule.at(next + 1, 0.0)).as_secs_f64()
                            * 1e3
                    ),
                );
            }
            // Hand over the sequences due by now (eqs. 15-16: newest stamp wins).
            let keys: Vec<u64> = pending.range(..=next).map(|(k, _)| *k).collect();
            for key in keys {
                let del = pending.remove(&key).expect("listed");
                // Every sequence here passed `sequence_fault` on arrival.
                for s in &del.sequences {
                    for (h, v) in seq.iter_mut().enumerate() {
                        load(v, &s.u[h * dims.m..(h + 1) * dims.m]);
                    }
                    match comp.offer(next, s.generation_step, &seq) {
                        Offer::Accepted => host.counters.inc("arrivals_accepted"),
                        Offer::Stale => host.counters.inc("arrivals_stale"),
                        Offer::Duplicate => host.counters.inc("arrivals_duplicate"),
                        Offer::FromFuture | Offer::WrongLength => {
                            host.counters.inc("arrivals_refused");
                            host.counters.reject(Reject::FromFuture.reason());
                        }
                    }
                }
            }
            // u(k) (eq. 18), y(k) (eq. 3).
            if i == 0 {
                u.fill(0.0);
            } else {
                comp.control(next, &mut u);
            }
            plant.output(&model, next);
            let header = host.header(next);
            let idx = comp.index(next);
            let out = AgentOutput {
                header: header.clone(),
                step: next,
                y: plant.y.as_slice()[..dims.p].to_vec(),
                u: u.as_slice()[..dims.m].to_vec(),
                control_stamp: comp.newest.map_or(-1, |s| s as i64),
                control_index: idx.map_or(-1, |x| x as i32),
            };
            let state = AgentState {
                header,
                step: next,
                x: plant.x.as_slice()[..dims.n].to_vec(),
                f_a: plant.f_a.as_slice()[..dims.qa].to_vec(),
                f_s: plant.f_s.as_slice()[..dims.qs].to_vec(),
            };
            host.publish(&out_pub, out.clone());
            host.publish(&state_pub, state.clone());
            last_sent = Some((out, state));
            // x(k+1).
            plant.advance(&model, &u);
            host.counters.last_step = Some(next);
            next += 1;
        }
        if next >= sc.steps {
            break;
        }
        let wake = if realtime && !use_sim_time {
            schedule.at(next, if i == 0 { 0.0 } else { AGENT_PHASE })
        } else {
            tokio::time::Instant::now() + std::time::Duration::from_secs(3600)
        };
        tokio::select! {
            Some(r) = control_stream.next() => match r {
                Ok((m, _)) => {
                    host.counters.inc("messages_in");
                    // A delivery with one malformed sequence is refused as a
                    // whole: the relay never sends one, so it is not the
                    // relay's and must not stand in for the real one.
                    let bad_seq = m.sequences.iter().find_map(|s| sequence_fault(s, i, model.tau_bar, dims.m, m.step));
                    if m.receiver as usize != i {
                        host.counters.reject(Reject::WrongReceiver.reason());
                    } else if let Some(r) = bad_seq {
                        host.counters.reject(r.reason());
                    } else if m.step < next && !realtime && resumed.is_none() {
                        host.counters.reject(Reject::Stale.reason());
                    } else if let Err(r) = validate::step(m.step, next) {
                        host.counters.reject(r.reason());
                    } else if realtime && m.step < next {
                        // Late in realtime: apply at the next step.
                        host.counters.inc("late_deliveries");
                        pending.entry(next).or_insert_with(|| ControlDelivery { step: next, receiver: m.receiver, ..Default::default() }).sequences.extend(m.sequences);
                    } else {
                        pending.entry(m.step).or_insert_with(|| ControlDelivery { step: m.step, receiver: m.receiver, ..Default::default() }).sequences.extend(m.sequences);
                    }
                }
                Err(e) => { host.counters.reject("undecodable"); log::debug!("bad control delivery: {e:?}"); }
            },
            Some(r) = clock_stream.next() => match r {
                Ok((c, _)) => {
                    let k = step_of(&c.clock, host.sample_ns);
                    // Lockstep: a clock far ahead of this agent would run it
                    // through every step at once: refused and counted. (With
                    // use_sim_time the agent follows whatever clock it gets.)
                    let check = if realtime { Ok(()) } else { validate::step(k, next) };
                    if let Err(r) = check {
                        host.counters.reject(r.reason());
                    } else {
                        clock_step = Some(clock_step.map_or(k, |s| s.max(k)));
                    }
                }
                Err(_) => host.counters.reject("undecodable"),
            },
            Some(r) = fault_stream.next() => match r {
                Ok((c, _)) => match fault_of_command(&c, i, next, &dims) {
                    Ok(f) => {
                        host.log(log::Level::Info, &format!("fault injected: {} {} component {} {} from step {}", f.shape.name(), f.kind.name(), f.component, f.amplitude, f.onset));
                        host.counters.inc("faults_injected");
                        plant.faults.inject(f);
                    }
                    Err(e) => {
                        host.counters.reject(Reject::BadField.reason());
                        host.log(log::Level::Warn, &format!("fault command refused: {e}"));
                    }
                },
                Err(_) => host.counters.reject("undecodable"),
            },
            _ = diag.tick() => {
                host.tick();
                if progress_mark == next {
                    if let Some((o, s)) = &last_sent {
                        host.publish(&out_pub, o.clone());
                        host.publish(&state_pub, s.clone());
                        host.counters.inc("republished");
                    }
                }
                progress_mark = next;
            },
            _ = tokio::time::sleep_until(wake) => {},
            _ = stopped(&mut stop) => break,
        }
    }
    host.publish_diagnostics();
    // Let the last samples go out before the participant closes.
    linger(&mut stop).await;
    Ok(())
}
