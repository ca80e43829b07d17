//! The observer as a ROS 2 node (`/leader/observer`, `/follower_i/observer`):
//! fault estimator and event trigger.
//!
//! In: `output` (ftc_msgs/AgentOutput of its agent). Out: `estimate`,
//! `trigger` (every step), `packet` (when the trigger fires),
//! `/ftc/step_done` (with the number of packets sent), `/diagnostics`.
//! Runs step k when its agent's output of step k has arrived, in both modes.
//! Settable at run time: trigger.eps, trigger.lambda, trigger.mu,
//! trigger.h, trigger.max_silence, trigger.stall_steps, trigger.law.

use std::collections::BTreeMap;

use ftc_msgs::ftc_msgs::{AgentOutput, Estimate, TriggerPacket, TriggerStatus};
use ftc_params::model::load;
use ftc_params::{Model, TriggerLaw};
use ftc_rosnode::host::as_f64;
use ftc_rosnode::run::{linger, stopped};
use ftc_rosnode::setup::NodeSetup;
use ftc_rosnode::topics::{self, QosClass};
use ftc_rosnode::validate::{self, Reject};
use ftc_rosnode::NodeHost;
use futures::StreamExt;
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim};
use ros2_client::{Context, ParameterValue};
use tokio::sync::watch;

use crate::{Observer, Trigger};

/// Parameters a user may change while the node runs.
pub const SETTABLE: &[&str] = &[
    "trigger.eps",
    "trigger.lambda",
    "trigger.mu",
    "trigger.h",
    "trigger.max_silence",
    "trigger.stall_steps",
    "trigger.law",
];

/// Checks a run-time parameter change (the reason goes back to the caller).
pub fn validate_param(name: &str, v: &ParameterValue) -> Result<(), String> {
    match name {
        "trigger.law" => match v {
            ParameterValue::String(s) if TriggerLaw::parse(s).is_some() => Ok(()),
            _ => Err(format!(
                "trigger.law must be one of {}",
                TriggerLaw::NAMES.join(", ")
            )),
        },
        "trigger.max_silence" | "trigger.stall_steps" => match v {
            ParameterValue::Integer(i) if *i >= 0 => Ok(()),
            _ => Err(format!("{name} must be an integer >= 0")),
        },
        _ => match as_f64(v) {
            Some(x) if x.is_finite() && name == "trigger.eps" && x >= 0.0 => Ok(()),
            Some(x) if x.is_finite() && name != "trigger.eps" && x > 0.0 => Ok(()),
            Some(x) => Err(format!(
                "{name} = {x} is out of range ({})",
                if name == "trigger.eps" { ">= 0" } else { "> 0" }
            )),
            None => Err(format!("{name} must be a number")),
        },
    }
}

ftc_rosnode::dim_node!(pub fn run => run_dim);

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
    let i = setup.agent.expect("an observer has an agent");
    let model = Model::new(&sc, d);
    let mut host = NodeHost::new(&ctx, &setup, SETTABLE, validate_param)?;
    let est_pub = host.publisher::<Estimate>(topics::ESTIMATE, QosClass::Step)?;
    let trig_pub = host.publisher::<TriggerStatus>(topics::TRIGGER, QosClass::Step)?;
    let packet_pub = host.publisher::<TriggerPacket>(topics::PACKET, QosClass::Step)?;
    let out_sub = host.subscription::<AgentOutput>(topics::OUTPUT, QosClass::Step)?;

    let mut observer = Observer::new(&model, &sc.x_hat0[i], &sc.f_a_hat0[i]);
    let mut trigger = Trigger::new(&model, sc.trigger[i].clone());
    let mut y = model.zeros();
    let mut u = model.zeros();
    let mut next: u64 = 0;
    let realtime = setup.mode == ftc_rosnode::Mode::Realtime;
    // What was sent for the last step, sent again if the graph stalls.
    let mut last_sent: Option<(Estimate, TriggerStatus, Option<TriggerPacket>, u32)> = None;
    let mut progress_mark = u64::MAX;
    // Respawned: continue after the last step the previous process completed.
    let resumed = setup.resume_step();
    if let Some(s) = resumed {
        let mut est = observer.estimate().clone();
        load(&mut est.x_hat, &setup.resume_vec("x_hat")?);
        load(&mut est.f_a_hat, &setup.resume_vec("f_a_hat")?);
        load(&mut est.f_s_hat, &setup.resume_vec("f_s_hat")?);
        load(&mut y, &setup.resume_vec("y")?);
        load(&mut u, &setup.resume_vec("u")?);
        observer.resume(&model, &est, &y, &u);
        let (mut xt, mut ft, mut ut) = (model.zeros(), model.zeros(), model.zeros());
        load(&mut xt, &setup.resume_vec("ref_x_hat")?);
        load(&mut ft, &setup.resume_vec("ref_f_a_hat")?);
        load(&mut ut, &setup.resume_vec("ref_u")?);
        trigger.resume(
            &model,
            setup.resume_u64("last_fire")?,
            &xt,
            &ft,
            &ut,
            s,
            setup.resume_f64("sigma")?,
            setup.resume_f64("err_norm")?,
            setup.resume_bool("in_stall"),
        );
        next = s + 1;
    }
    let mut pending: BTreeMap<u64, AgentOutput> = BTreeMap::new();
    let stream = out_sub.stream();
    futures::pin_mut!(stream);
    let mut diag = tokio::time::interval(std::time::Duration::from_millis(1000));
    host.ready();

    while next < sc.steps {
        // Realtime: a node that (re)starts mid-run, or an input that never
        // comes, must not block it: go on with the oldest step at hand.
        if realtime && !pending.contains_key(&next) {
            if let Some((&k, _)) = pending.iter().next() {
                if k > next {
                    host.counters.add("skipped_steps", k - next);
                    next = k;
                }
            }
        }
        while let Some(o) = pending.remove(&next) {
            load(&mut y, &o.y);
            load(&mut u, &o.u);
            let est = observer.step(&model, &y, &u);
            let st = trigger.step(&model, next, est, &u);
            let header = host.header(next);
            let e = Estimate {
                header: header.clone(),
                step: next,
                x_hat: est.x_hat.as_slice()[..dims.n].to_vec(),
                f_a_hat: est.f_a_hat.as_slice()[..dims.qa].to_vec(),
                f_s_hat: est.f_s_hat.as_slice()[..dims.qs].to_vec(),
                residual: est.residual.as_slice()[..dims.p].to_vec(),
            };
            let packet = st.fired.then(|| TriggerPacket {
                header: header.clone(),
                agent: i as u32,
                stamp_step: next,
                x_hat: e.x_hat.clone(),
                f_a_hat: e.f_a_hat.clone(),
                u: o.u.clone(),
            });
            let t = TriggerStatus {
                header,
                step: next,
                fired: st.fired,
                err_norm: st.err_norm,
                threshold: st.threshold,
                sigma: st.sigma,
                silent_steps: st.silent_steps,
                stall: st.stall_started,
            };
            if st.stall_started {
                host.counters.warning = Some(format!(
                    "trigger stalled at step {next}: silent {} steps with ||e|| = {:.4}",
                    st.silent_steps, st.err_norm
                ));
                host.log(log::Level::Warn, &format!(
                    "step {next}: no transmission for {} steps while ||e|| = {:.4} > eps: the trigger has stalled",
                    st.silent_steps, st.err_norm
                ));
            } else if st.fired {
                host.counters.warning = None;
            }
            // What the relay waits for first (the step's critical path),
            // then what the collector and the recorder read.
            let packet_copy = packet.clone();
            let sent = if let Some(p) = packet {
                host.publish(&packet_pub, p);
                host.counters.inc("transmissions");
                1
            } else {
                0
            };
            host.step_done(next, sent);
            host.publish(&est_pub, e.clone());
            host.publish(&trig_pub, t.clone());
            last_sent = Some((e, t, packet_copy, sent));
            next += 1;
        }
        if next >= sc.steps {
            break;
        }
        tokio::select! {
            Some(r) = stream.next() => match r {
                Ok((m, _)) => {
                    host.counters.inc("messages_in");
                    let check = validate::vector(&m.y, dims.p)
                        .and_then(|_| validate::vector(&m.u, dims.m))
                        .and_then(|_| validate::step(m.step, next))
                        .and(validate::refuse(m.step < next && resumed.is_none(), Reject::Stale))
                        .and(validate::refuse(pending.contains_key(&m.step), Reject::Duplicate));
                    match check {
                        Ok(()) if m.step < next => host.counters.inc("replayed_ignored"),
                        Ok(()) => { pending.insert(m.step, m); }
                        Err(r) => host.counters.reject(r.reason()),
                    }
                }
                Err(_) => host.counters.reject("undecodable"),
            },
            Some((name, value)) = host.next_param() => {
                apply_param(&mut trigger, &name, &value);
                host.log(log::Level::Info, &format!("parameter {name} set to {value:?}"));
            },
            _ = diag.tick() => {
                host.tick();
                if progress_mark == next {
                    if let Some((e, t, p, sent)) = &last_sent {
                        let step = e.step;
                        host.publish(&est_pub, e.clone());
                        host.publish(&trig_pub, t.clone());
                        if let Some(p) = p {
                            host.publish(&packet_pub, p.clone());
                        }
                        host.step_done(step, *sent);
                        host.counters.inc("republished");
                    }
                }
                progress_mark = next;
            },
            _ = stopped(&mut stop) => break,
        }
    }
    host.publish_diagnostics();
    linger(&mut stop).await;
    Ok(())
}

fn apply_param<D: Dim>(t: &mut Trigger<D>, name: &str, v: &ParameterValue)
where
    DefaultAllocator: Allocator<D>,
{
    let p = &mut t.params;
    match (name, v) {
        ("trigger.law", ParameterValue::String(s)) => p.law = TriggerLaw::parse(s).unwrap_or(p.law),
        ("trigger.max_silence", ParameterValue::Integer(i)) => p.max_silence = *i as u64,
        ("trigger.stall_steps", ParameterValue::Integer(i)) => p.stall_steps = *i as u64,
        (_, v) => {
            if let Some(x) = as_f64(v) {
                match name {
                    "trigger.eps" => p.eps = x,
                    "trigger.lambda" => p.lambda = x,
                    "trigger.mu" => p.mu = x,
                    "trigger.h" => p.h = x,
                    _ => {}
                }
            }
        }
    }
}
