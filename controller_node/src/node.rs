//! The controller as a ROS 2 node (`/follower_i/controller`).
//!
//! In: `packets_in` (ftc_msgs/PacketDelivery: the trigger packets the relay
//! hands over at step k). Out: `control` (ftc_msgs/ControlSequence, when it
//! recomputes), `/ftc/step_done` (with the number of sequences sent),
//! `/diagnostics`. Runs step k when the relay's delivery of step k has
//! arrived, in both modes.

use std::collections::BTreeMap;

use ftc_msgs::ftc_msgs::{ControlSequence, PacketDelivery};
use ftc_params::model::load;
use ftc_params::{Model, Vect};
use ftc_rosnode::run::{linger, stopped};
use ftc_rosnode::setup::NodeSetup;
use ftc_rosnode::topics::{self, QosClass};
use ftc_rosnode::validate::{self, Reject};
use ftc_rosnode::NodeHost;
use futures::StreamExt;
use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim};
use ros2_client::Context;
use tokio::sync::watch;

use crate::{Controller, PacketRef, Receive};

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
    let i = setup.agent.expect("a controller has an agent");
    let model = Model::new(&sc, d);
    let mut host = NodeHost::new(&ctx, &setup, &[], |_, _| Ok(()))?;
    let ctl_pub = host.publisher::<ControlSequence>(topics::CONTROL, QosClass::Step)?;
    let sub = host.subscription::<PacketDelivery>(topics::PACKETS_IN, QosClass::Deliveries)?;

    let mut ctl = Controller::new(&sc, &model, i);
    let sources: Vec<usize> = ctl.source_agents().collect();
    let mut bufs: (Vect<D>, Vect<D>, Vect<D>) = (model.zeros(), model.zeros(), model.zeros());
    let mut next: u64 = 0;
    let realtime = setup.mode == ftc_rosnode::Mode::Realtime;
    // What was sent for the last step, sent again if the graph stalls.
    let mut last_sent: Option<(u64, Option<ControlSequence>, u32)> = None;
    let mut progress_mark = u64::MAX;
    // Respawned: continue after the last step the relay closed; the
    // deliveries before it (the relay's history) rebuild the held packets.
    let resumed = setup.resume_step();
    if let Some(s) = resumed {
        next = s + 1;
    }
    let mut pending: BTreeMap<u64, PacketDelivery> = BTreeMap::new();
    let stream = sub.stream();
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
        while let Some(del) = pending.remove(&next) {
            absorb(&mut host, &mut ctl, &mut bufs, &del, next);
            let mut sent = 0;
            let mut last_ctl = None;
            if let Some(seq) = ctl.step(&model, next) {
                let mut flat = Vec::with_capacity(seq.len() * dims.m);
                for v in seq {
                    flat.extend_from_slice(&v.as_slice()[..dims.m]);
                }
                let m = ControlSequence {
                    header: host.header(next),
                    agent: i as u32,
                    generation_step: next,
                    horizon: model.tau_bar as u32,
                    m: dims.m as u32,
                    u: flat,
                };
                host.publish(&ctl_pub, m.clone());
                last_ctl = Some(m);
                host.counters.inc("sequences");
                sent = 1;
            }
            host.step_done(next, sent);
            last_sent = Some((next, last_ctl, sent));
            log::trace!("step {next} done, sent {sent}");
            next += 1;
        }
        if next >= sc.steps {
            break;
        }
        tokio::select! {
            Some(r) = stream.next() => match r {
                Ok((m, _)) => {
                    host.counters.inc("messages_in");
                    // A delivery with one malformed packet is refused as a
                    // whole (the relay never sends one), so it cannot take
                    // the place of the relay's delivery of that step.
                    let dims = host.setup.scenario.dims;
                    let bad_packet = m.packets.iter().find_map(|p| packet_fault(p, &sources, &dims, m.step));
                    if m.receiver as usize != i {
                        host.counters.reject(Reject::WrongReceiver.reason());
                    } else if let Some(r) = bad_packet {
                        host.counters.reject(r.reason());
                    } else if m.step < next && resumed.is_some() {
                        // History from before a respawn: rebuild the held packets only.
                        absorb(&mut host, &mut ctl, &mut bufs, &m, m.step);
                        ctl.clear_fresh();
                        host.counters.inc("replayed");
                    } else if m.step < next {
                        log::debug!("delivery of step {} refused as stale (next {next})", m.step);
                        host.counters.reject(Reject::Stale.reason());
                    } else if let Err(r) = validate::step(m.step, next) {
                        host.counters.reject(r.reason());
                    } else if let std::collections::btree_map::Entry::Vacant(e) = pending.entry(m.step) {
                        e.insert(m);
                    } else {
                        log::debug!("delivery of step {} refused as duplicate (next {next})", m.step);
                        host.counters.reject(Reject::Duplicate.reason());
                    }
                }
                Err(_) => host.counters.reject("undecodable"),
            },
            _ = diag.tick() => {
                host.tick();
                if progress_mark == next {
                    if let Some((step, c, sent)) = &last_sent {
                        if let Some(c) = c {
                            host.publish(&ctl_pub, c.clone());
                        }
                        host.step_done(*step, *sent);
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

/// What is wrong with a packet delivered for step `step`, if anything: a
/// sender this controller does not use, wrong lengths, a number that is
/// not finite, a stamp far ahead.
fn packet_fault(
    p: &ftc_msgs::ftc_msgs::TriggerPacket,
    sources: &[usize],
    dims: &ftc_params::Dims,
    step: u64,
) -> Option<Reject> {
    if !sources.contains(&(p.agent as usize)) {
        return Some(Reject::UnknownAgent);
    }
    validate::vector(&p.x_hat, dims.n)
        .and_then(|_| validate::vector(&p.f_a_hat, dims.qa))
        .and_then(|_| validate::vector(&p.u, dims.m))
        .and_then(|_| validate::step(p.stamp_step, step.saturating_add(1)))
        .err()
}

/// Hands every packet of a delivery to the core, as of step `now`.
fn absorb<D: Dim + Copy>(
    host: &mut NodeHost,
    ctl: &mut Controller<D>,
    bufs: &mut (Vect<D>, Vect<D>, Vect<D>),
    del: &PacketDelivery,
    now: u64,
) where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    // Every packet here passed `packet_fault` on arrival.
    for p in &del.packets {
        let agent = p.agent as usize;
        load(&mut bufs.0, &p.x_hat);
        load(&mut bufs.1, &p.f_a_hat);
        load(&mut bufs.2, &p.u);
        let r = ctl.receive(
            now,
            PacketRef {
                agent,
                stamp: p.stamp_step,
                x_hat: &bufs.0,
                f_a_hat: &bufs.1,
                u: &bufs.2,
            },
        );
        match r {
            Receive::Accepted => host.counters.inc("arrivals_accepted"),
            Receive::Stale => host.counters.inc("arrivals_stale"),
            Receive::Duplicate => host.counters.inc("arrivals_duplicate"),
            Receive::UnknownSource | Receive::FromFuture => {
                host.counters.inc("arrivals_refused");
                host.counters.reject(Reject::FromFuture.reason());
            }
        }
    }
}
