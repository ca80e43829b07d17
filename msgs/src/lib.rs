//! The message types of ftc-mas, generated at build time from the `.msg`
//! files of the ROS 2 interface package `ftc_msgs` (this directory, which
//! colcon builds for C++ and Python) and from copies of the standard
//! Jazzy definitions the suite also publishes (`deps/`).
//!
//! Every suite message carries a `std_msgs/Header` (stamp = the step's sim
//! time, frame_id = the agent) and the step index.

#![allow(clippy::derive_partial_eq_without_eq)]

include!(concat!(env!("OUT_DIR"), "/generated.rs"));

/// What the suite needs to know of a message type.
pub trait RosMsg:
    ros2_client::Message + Clone + PartialEq + std::fmt::Debug + Send + Sync + 'static
{
    const PACKAGE: &'static str;
    const NAME: &'static str;
    /// The `.msg` text.
    const DEFINITION: &'static str;
    /// Direct dependencies, as "pkg/Type".
    const DEPENDENCIES: &'static [&'static str];

    /// The ROS 2 type name, e.g. `ftc_msgs/msg/AgentOutput`.
    fn ros_name() -> String {
        format!("{}/msg/{}", Self::PACKAGE, Self::NAME)
    }

    fn type_name() -> ros2_client::MessageTypeName {
        ros2_client::MessageTypeName::new(Self::PACKAGE, Self::NAME)
    }
}

// The machines read the packets and sequences they are handed in place
// (`ftc_params::view`), without a copy between the transport and them.
ftc_params::impl_packet_view!(ftc_msgs::TriggerPacket);
ftc_params::impl_sequence_view!(ftc_msgs::ControlSequence);

/// A message and its row (the plain struct of `ftc_params::view` with the
/// same fields, without the header): `from_row` and `into_row`, written
/// once for every node and the collector.
macro_rules! row_conversions {
    ($($msg:ty => $row:ident { $($f:ident),* $(,)? };)*) => {$(
        impl $msg {
            pub fn from_row(header: std_msgs::Header, r: ftc_params::view::$row) -> $msg {
                Self { header, $($f: r.$f),* }
            }
            pub fn into_row(self) -> ftc_params::view::$row {
                ftc_params::view::$row { $($f: self.$f),* }
            }
        }
    )*};
}

row_conversions! {
    ftc_msgs::AgentState => StateRow { step, x, f_a, f_s };
    ftc_msgs::AgentOutput => OutputRow {
        step, y, u, control_stamp, control_index, control_sequence
    };
    ftc_msgs::Estimate => EstimateRow { step, x_hat, f_a_hat, f_s_hat, residual };
    ftc_msgs::TriggerStatus => TriggerRow {
        step, fired, err_norm, threshold, sigma, silent_steps, stall
    };
    ftc_msgs::TriggerPacket => Packet {
        agent, stamp_step, x_hat, f_a_hat, u, control_stamp, control_sequence
    };
    ftc_msgs::ControlSequence => Sequence { agent, generation_step, horizon, m, u };
}

/// The `.msg` text and direct dependencies of "pkg/Type".
pub fn definition(full_name: &str) -> Option<(&'static str, &'static [&'static str])> {
    DEFINITIONS
        .iter()
        .find(|(n, _, _)| *n == full_name)
        .map(|(_, t, d)| (*t, *d))
}

/// The schema text rosbag2 writes into MCAP for a type (`ros2msg` encoding):
/// its definition, then each dependency once, depth first, each after a
/// line of 80 `=` and `MSG: pkg/Type`.
pub fn mcap_schema(full_name: &str) -> Option<String> {
    let (text, deps) = definition(full_name)?;
    let mut out = text.trim_end().to_string();
    let mut seen: Vec<&str> = Vec::new();
    let mut stack: Vec<&str> = deps.iter().rev().copied().collect();
    while let Some(d) = stack.pop() {
        if seen.contains(&d) {
            continue;
        }
        seen.push(d);
        let (t, dd) = definition(d)?;
        out.push('\n');
        out.push_str(&"=".repeat(80));
        out.push_str(&format!("\nMSG: {d}\n"));
        out.push_str(t.trim_end());
        for x in dd.iter().rev() {
            stack.push(x);
        }
    }
    out.push('\n');
    Some(out)
}

impl builtin_interfaces::Time {
    /// Time of step k at `sample_ns` nanoseconds per step.
    pub fn of_step(step: u64, sample_ns: u64) -> builtin_interfaces::Time {
        let ns = step as u128 * sample_ns as u128;
        builtin_interfaces::Time {
            sec: (ns / 1_000_000_000).min(i32::MAX as u128) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// Nanoseconds since 0 (negative times clamp to 0).
    pub fn as_nanos(&self) -> u64 {
        if self.sec < 0 {
            return 0;
        }
        self.sec as u64 * 1_000_000_000 + self.nanosec as u64
    }
}

impl std_msgs::Header {
    /// The header of agent `frame_id`'s message of step k.
    pub fn of_step(step: u64, sample_ns: u64, frame_id: &str) -> std_msgs::Header {
        std_msgs::Header {
            stamp: builtin_interfaces::Time::of_step(step, sample_ns),
            frame_id: frame_id.to_string(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `clone_from` copies field by field into the vectors the target
    /// has (the derive's would allocate a new message and drop the old).
    #[test]
    fn clone_from_reuses_the_targets_vectors() {
        let mut a = ftc_msgs::AgentState {
            step: 7,
            x: vec![1.0, 2.0, 3.0],
            f_a: vec![0.5],
            ..Default::default()
        };
        a.header.frame_id = "follower_1".into();
        let mut b = ftc_msgs::AgentState {
            x: vec![0.0; 3],
            f_a: vec![0.0; 2],
            ..Default::default()
        };
        b.header.frame_id = String::with_capacity(16);
        let (x, f_a, id) = (b.x.as_ptr(), b.f_a.as_ptr(), b.header.frame_id.as_ptr());
        b.clone_from(&a);
        assert_eq!(b, a);
        assert_eq!(b.x.as_ptr(), x);
        assert_eq!(b.f_a.as_ptr(), f_a);
        assert_eq!(b.header.frame_id.as_ptr(), id);
        assert_eq!(a.clone(), a);
    }

    #[test]
    fn generated_layout_follows_the_msg_files() {
        let m = ftc_msgs::AgentOutput::default();
        let _: (&std_msgs::Header, u64, &Vec<f64>, &Vec<f64>, i64, i32) = (
            &m.header,
            m.step,
            &m.y,
            &m.u,
            m.control_stamp,
            m.control_index,
        );
        assert_eq!(ftc_msgs::StepDone::READY, u64::MAX);
        assert_eq!(diagnostic_msgs::DiagnosticStatus::WARN, 1u8);
        assert_eq!(
            <ftc_msgs::TriggerPacket as RosMsg>::ros_name(),
            "ftc_msgs/msg/TriggerPacket"
        );
        assert_eq!(
            <ftc_msgs::PacketDelivery as RosMsg>::DEPENDENCIES,
            &["std_msgs/Header", "ftc_msgs/TriggerPacket"]
        );
    }

    #[test]
    fn mcap_schema_lists_each_dependency_once() {
        let s = mcap_schema("ftc_msgs/PacketDelivery").unwrap();
        assert!(s.starts_with("# What the relay hands"));
        assert_eq!(s.matches("MSG: std_msgs/Header").count(), 1);
        assert_eq!(s.matches("MSG: builtin_interfaces/Time").count(), 1);
        assert_eq!(s.matches("MSG: ftc_msgs/TriggerPacket").count(), 1);
        assert!(s.contains(&format!("{}\nMSG: ", "=".repeat(80))));
    }

    #[test]
    fn step_stamps() {
        let t = builtin_interfaces::Time::of_step(150, 10_000_000);
        assert_eq!((t.sec, t.nanosec), (1, 500_000_000));
        assert_eq!(t.as_nanos(), 1_500_000_000);
    }
}
