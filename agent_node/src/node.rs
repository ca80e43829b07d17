//! The agent as a ROS 2 node (`/leader/agent`, `/follower_i/agent`): the
//! topic wiring of [`AgentMachine`] (`machine.rs` has the protocol).
//!
//! In: `control_in` (ftc_msgs/ControlDelivery, followers: the sequences the
//! relay hands over at step k), `fault_inject` (ftc_msgs/FaultCommand),
//! `/clock` (the leader in lockstep, every agent with use_sim_time). Out:
//! `output` (y(k), u(k)), `state` (ground truth), `/diagnostics`.

use ftc_msgs::ftc_msgs::{AgentOutput, AgentState, ControlDelivery, ControlSequence};
use ftc_msgs::rosgraph_msgs::Clock;
use ftc_params::Model;
use ftc_rosnode::bus::Pub;
use ftc_rosnode::runner::{self, Machine, Wiring};
use ftc_rosnode::setup::{Mode, NodeSetup};
use ftc_rosnode::time::step_of;
use ftc_rosnode::topics::{self, QosClass};
use ftc_rosnode::NodeHost;

use crate::machine::{AgentIn, AgentMachine, AgentOut, Clocking, Delivery, FaultCommand, Resume};

pub use crate::machine::AGENT_PHASE;

/// Where the agent's outputs go.
struct Topics {
    output: Pub<AgentOutput>,
    state: Pub<AgentState>,
}

impl<M: Machine<Input = AgentIn<ControlSequence>, Output = AgentOut>> Wiring<M> for Topics {
    fn publish(&mut self, host: &mut NodeHost, _: &M, out: AgentOut) {
        match out {
            AgentOut::Output(o) => {
                host.publish(&self.output, AgentOutput::from_row(host.header(o.step), o));
            }
            AgentOut::State(s) => {
                host.publish(&self.state, AgentState::from_row(host.header(s.step), s));
            }
            AgentOut::Log(level, text) => host.log(level, &text),
        }
    }
}

/// What makes the agent's steps due, from its setup and (realtime on
/// the wall clock) the time of step 0.
pub fn clocking(setup: &NodeSetup, start_ns: u64) -> Clocking {
    match (setup.mode, setup.use_sim_time) {
        (Mode::Lockstep, _) => Clocking::Lockstep,
        (Mode::Realtime, true) => Clocking::SimTime,
        (Mode::Realtime, false) => {
            let s = ftc_rosnode::time::Schedule::new(start_ns, setup.period_ms);
            Clocking::Schedule {
                start_ns: s.start_ns,
                period_ns: s.period_ns,
            }
        }
    }
}

ftc_rosnode::dim_node! {
    /// Entry point (binary and container).
    pub fn run<D>(ctx, setup, stop, d) {
        let i = setup.agent.expect("an agent node has an agent");
        let mut host = NodeHost::new(&ctx, &setup, &[], |_, _| Ok(()))?;
        let topics = Topics {
            output: host.publisher(topics::OUTPUT, QosClass::Step)?,
            state: host.publisher(topics::STATE, QosClass::Step)?,
        };
        let resume = ftc_rosnode::resume::decode::<Resume>(&setup.params)?;
        let control_sub = (i > 0)
            .then(|| host.subscription::<ControlDelivery>(topics::CONTROL_IN, QosClass::Deliveries))
            .transpose()?;
        let clock_sub = clocking(&setup, 0)
            .wants_clock(i)
            .then(|| host.subscription::<Clock>(topics::CLOCK, QosClass::Clock))
            .transpose()?;
        let fault_sub = host.subscription(topics::FAULT_INJECT, QosClass::Command)?;
        // Realtime: no step before the relay has fixed step 0 (once every
        // node is up), unless given by hand.
        let start_sub = (setup.mode == Mode::Realtime)
            .then(|| host.subscription::<Clock>(topics::START_TIME, QosClass::Clock))
            .transpose()?;
        let mut start_ns = 0;
        if let (Some(s), false) = (&start_sub, setup.use_sim_time) {
            let mut stop = stop.clone();
            match runner::start_time(&mut host, s, &mut stop).await {
                Some(t) => start_ns = t,
                None => return Ok(()),
            }
        }
        let machine = AgentMachine::new(
            &setup.scenario,
            Model::new(&setup.scenario, d),
            i,
            clocking(&setup, start_ns),
            resume.as_ref(),
        )
        .with_run_token(setup.run_token);
        let sample_ns = host.sample_ns;
        let mut inputs = vec![runner::input(
            &fault_sub,
            |c: ftc_msgs::ftc_msgs::FaultCommand| {
                AgentIn::Fault(FaultCommand {
                    agent: c.agent,
                    kind: c.kind,
                    component: c.component,
                    shape: c.shape,
                    onset: c.onset,
                    end: c.end,
                    amplitude: c.amplitude,
                    frequency: c.frequency,
                    phase: c.phase,
                    offset: c.offset,
                    period: c.period,
                    duty: c.duty,
                    tau: c.tau,
                })
            },
        )];
        if let Some(s) = &control_sub {
            inputs.push(runner::input(s, |m: ControlDelivery| {
                AgentIn::Delivery(Delivery {
                    step: m.step,
                    receiver: m.receiver,
                    sequences: m.sequences,
                    token: m.run_token,
                })
            }));
        }
        if let Some(s) = &clock_sub {
            inputs.push(runner::input(s, move |c: Clock| {
                AgentIn::Clock(step_of(&c.clock, sample_ns))
            }));
        }
        host.log(
            log::Level::Info,
            &format!(
                "agent {} up ({} mode)",
                ftc_params::agent_name(i),
                setup.mode.name()
            ),
        );
        let inputs = futures::stream::select_all(inputs);
        runner::run(host, machine, topics, inputs, stop).await
    }
}
