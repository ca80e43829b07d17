//! The controller as a ROS 2 node (`/follower_i/controller`): the topic
//! wiring of [`ControllerMachine`] (`machine.rs` has the protocol).
//!
//! In: `packets_in` (ftc_msgs/PacketDelivery: the trigger packets the relay
//! hands over at step k). Out: `control` (ftc_msgs/ControlSequence, when it
//! recomputes), `/ftc/step_done` (with the number of sequences sent),
//! `/diagnostics`.

use ftc_msgs::ftc_msgs::{ControlSequence, PacketDelivery, TriggerPacket};
use ftc_params::Model;
use ftc_rosnode::bus::Pub;
use ftc_rosnode::runner::{self, Machine, Wiring};
use ftc_rosnode::setup::Mode;
use ftc_rosnode::topics::{self, QosClass};
use ftc_rosnode::NodeHost;

use crate::machine::{ControllerIn, ControllerMachine, ControllerOut, Delivery, Resume};

/// Where the controller's outputs go.
struct Topics {
    control: Pub<ControlSequence>,
}

impl<M: Machine<Input = ControllerIn<TriggerPacket>, Output = ControllerOut>> Wiring<M> for Topics {
    fn publish(&mut self, host: &mut NodeHost, _: &M, out: ControllerOut) {
        match out {
            ControllerOut::Sequence(s) => {
                host.publish(
                    &self.control,
                    ControlSequence::from_row(host.header(s.generation_step), s),
                );
            }
            ControllerOut::StepDone { step, sent } => host.step_done(step, sent),
        }
    }
}

ftc_rosnode::dim_node! {
    /// Entry point (binary and container).
    pub fn run<D>(ctx, setup, stop, d) {
        let i = setup.agent.expect("a controller has an agent");
        let mut host = NodeHost::new(&ctx, &setup, &[], |_, _| Ok(()))?;
        let topics = Topics {
            control: host.publisher(topics::CONTROL, QosClass::Step)?,
        };
        let sub = host.subscription(topics::PACKETS_IN, QosClass::Deliveries)?;
        let resume = ftc_rosnode::resume::decode::<Resume>(&setup.params)?;
        let machine = ControllerMachine::new(
            &setup.scenario,
            Model::new(&setup.scenario, d),
            i,
            setup.mode == Mode::Realtime,
            resume.as_ref(),
        )
        .with_run_token(setup.run_token);
        let inputs = runner::input(&sub, |m: PacketDelivery| {
            ControllerIn::Delivery(Delivery {
                step: m.step,
                receiver: m.receiver,
                packets: m.packets,
                token: m.run_token,
            })
        });
        runner::run(host, machine, topics, inputs, stop).await
    }
}
