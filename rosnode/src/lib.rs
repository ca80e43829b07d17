//! What every ftc-mas ROS 2 node shares, on ros2-client (RustDDS): the ROS
//! command line (`--ros-args ...`, parsed here because ros2-client parses
//! none), `ROS_DOMAIN_ID`, names and remapping, the topic table and its
//! QoS, parameter declaration and run-time setting, `/diagnostics`,
//! `/rosout`, `/clock` as `rosgraph_msgs/Clock`, and the lockstep protocol.
//!
//! A node is a state machine (in its own crate, no I/O) that [`runner::run`]
//! drives over a [`NodeHost`]; the node binaries run
//! one each in its own process, the launcher's container runs them all on
//! one shared [`ros2_client::Context`].

pub mod args;
pub mod bus;
pub mod diag;
pub mod host;
pub mod names;
pub mod resume;
pub mod run;
pub mod runner;
pub mod security;
pub mod setup;
pub mod time;
pub mod topics;
pub use ftc_params::validate;

pub use args::{ArgError, RosArgs};
pub use diag::Counters;
pub use host::NodeHost;
pub use setup::{Mode, NodeSetup, Role};

/// `ROS_DOMAIN_ID` (default 0), checked.
pub fn domain_id() -> Result<u16, String> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(s) if s.trim().is_empty() => Ok(0),
        Ok(s) => match s.trim().parse::<u16>() {
            Ok(d) if d <= 232 => Ok(d),
            _ => Err(format!(
                "ROS_DOMAIN_ID '{s}' is not a domain id; expected an integer 0..=232"
            )),
        },
    }
}

/// A DDS participant in the domain `ROS_DOMAIN_ID` names. With
/// `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` it uses the loopback interface
/// only (as ROS 2 does: nothing leaves the host).
pub fn context() -> Result<ros2_client::Context, String> {
    context_with(&|k| std::env::var(k).ok())
}

/// [`context`] with the `ROS_SECURITY_*` variables read through `env`
/// (the launcher gives its own participant the enclave `/ftc_launch`).
pub fn context_with(env: &dyn Fn(&str) -> Option<String>) -> Result<ros2_client::Context, String> {
    context_in(domain_id()?, env)
}

/// [`context_with`] in domain `d` (a test's participants, each in its
/// test's domain, without touching the process environment).
pub fn context_in(
    d: u16,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<ros2_client::Context, String> {
    use ros2_client::dds::rustdds::DomainParticipantBuilder;
    if (102..=214).contains(&d) {
        log::warn!(
            "ROS_DOMAIN_ID {d}: its DDS ports lie in Linux's ephemeral port range; \
             a port taken by another socket can make this node undiscoverable \
             (ROS 2 advises 0..=101 or 215..=232)"
        );
    }
    let local = std::env::var("ROS_AUTOMATIC_DISCOVERY_RANGE")
        .is_ok_and(|v| v.eq_ignore_ascii_case("LOCALHOST"));
    let mut b = DomainParticipantBuilder::new(d);
    if local {
        b = b.with_only_networks([std::net::IpAddr::V4(std::net::Ipv4Addr::LOCALHOST)]);
    }
    // DDS Security (ROS_SECURITY_*): the enclave's files are checked first.
    let sec = security::configure(security::from_env(env)?)?;
    #[cfg(feature = "security")]
    if let Some(s) = &sec {
        use ros2_client::dds::rustdds::DomainParticipantSecurityConfigFiles;
        b = b.builtin_security(
            DomainParticipantSecurityConfigFiles::with_ros_default_names(&s.dir, String::new()),
        );
    }
    let dp = b.build().map_err(|e| match &sec {
        Some(s) => format!(
            "cannot create the secure DDS participant of enclave {} ({}) in domain {d}: {e:?}",
            s.enclave,
            s.dir.display()
        ),
        None => format!("cannot create the DDS participant in domain {d}: {e:?}"),
    })?;
    ros2_client::Context::from_domain_participant(dp)
        .map_err(|e| format!("cannot create the ROS context in domain {d}: {e:?}"))
}

/// Nanoseconds per step for a scenario's sample time.
pub fn sample_ns(sample_time: f64) -> u64 {
    (sample_time * 1e9).round().max(1.0) as u64
}
