//! The observer as a ROS 2 node (`/leader/observer`, `/follower_i/observer`):
//! the topic wiring of [`ObserverMachine`] (`machine.rs` has the protocol).
//!
//! In: `output` (ftc_msgs/AgentOutput of its agent). Out: `estimate`,
//! `trigger` (every step), `packet` (when the trigger fires),
//! `/ftc/step_done` (with the number of packets sent), `/diagnostics`.
//! Settable at run time: trigger.eps, trigger.lambda, trigger.mu,
//! trigger.h, trigger.max_silence, trigger.stall_steps, trigger.law.

use ftc_msgs::ftc_msgs::{AgentOutput, Estimate, TriggerPacket, TriggerStatus};
use ftc_params::{Model, ParamValue, TriggerLaw};
use ftc_rosnode::bus::Pub;
use ftc_rosnode::host::as_f64;
use ftc_rosnode::runner::{self, Machine, Wiring};
use ftc_rosnode::setup::Mode;
use ftc_rosnode::topics::{self, QosClass};
use ftc_rosnode::NodeHost;
use ros2_client::ParameterValue;

use crate::machine::{ObserverIn, ObserverMachine, ObserverOut, Resume};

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

/// Where the observer's outputs go.
struct Topics {
    estimate: Pub<Estimate>,
    trigger: Pub<TriggerStatus>,
    packet: Pub<TriggerPacket>,
}

impl<M: Machine<Input = ObserverIn, Output = ObserverOut>> Wiring<M> for Topics {
    fn publish(&mut self, host: &mut NodeHost, _: &M, out: ObserverOut) {
        match out {
            ObserverOut::Packet(p) => {
                host.publish(
                    &self.packet,
                    TriggerPacket::from_row(host.header(p.stamp_step), p),
                );
            }
            ObserverOut::StepDone { step, sent } => host.step_done(step, sent),
            ObserverOut::Estimate(e) => {
                host.publish(&self.estimate, Estimate::from_row(host.header(e.step), e));
            }
            ObserverOut::Trigger(t) => {
                host.publish(
                    &self.trigger,
                    TriggerStatus::from_row(host.header(t.step), t),
                );
            }
            ObserverOut::Log(level, text) => host.log(level, &text),
        }
    }

    fn param(&self, name: &str, value: &ParamValue) -> Option<ObserverIn> {
        Some(ObserverIn::SetParam(name.to_string(), value.clone()))
    }
}

ftc_rosnode::dim_node! {
    /// Entry point (binary and container).
    pub fn run<D>(ctx, setup, stop, d) {
        let i = setup.agent.expect("an observer has an agent");
        let mut host = NodeHost::new(&ctx, &setup, SETTABLE, validate_param)?;
        let topics = Topics {
            estimate: host.publisher(topics::ESTIMATE, QosClass::Step)?,
            trigger: host.publisher(topics::TRIGGER, QosClass::Step)?,
            packet: host.publisher(topics::PACKET, QosClass::Step)?,
        };
        let out_sub = host.subscription(topics::OUTPUT, QosClass::Step)?;
        let resume = ftc_rosnode::resume::decode::<Resume>(&setup.params)?;
        let machine = ObserverMachine::checked(
            &setup.scenario,
            Model::new(&setup.scenario, d),
            i,
            setup.mode == Mode::Realtime,
            resume.as_ref(),
        )?;
        let inputs = runner::input(&out_sub, |o: AgentOutput| ObserverIn::Output(o.into_row()));
        runner::run(host, machine, topics, inputs, stop).await
    }
}
