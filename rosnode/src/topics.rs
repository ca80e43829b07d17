//! Every topic of the suite, once: name, type, QoS, who publishes and who
//! subscribes. Nodes, the launcher and `ftc topics` (the README's table)
//! all read this table.

use std::time::Duration;

use ros2_client::qos::{Durability, History, QosProfile, WhenFull};

/// How many acknowledged samples over its depth a RustDDS writer may hold
/// before it cleans them (third_party/patches/rustdds/06-*): a reader that
/// matches late gets those too.
pub const WRITER_HISTORY_SLACK: usize = 32;

/// What a reader of a volatile topic keeps per writer
/// ([`QosClass::reader_depth`]).
pub const VOLATILE_BURST_PER_WRITER: usize = 4;

/// At most how many nodes a graph of `agents` agents has (an agent,
/// observer and controller each, the relay, the recorder, the live view
/// and the launcher's collector): every one of them writes READY.
pub const fn graph_nodes_at_most(agents: usize) -> usize {
    3 * agents + 3
}

/// The QoS classes the suite uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QosClass {
    /// Per-step data: reliable, transient-local, keep last 64. Reliable
    /// because lockstep needs every sample; transient-local so a node that
    /// matches late (or is respawned) gets the recent history. Best-effort
    /// and volatile subscribers (e.g. `ros2 topic echo`) match it too.
    Step,
    /// Relay deliveries: as Step but keep last 1024, so a respawned
    /// controller or agent can rebuild what it held from the history.
    Deliveries,
    /// /clock: reliable, transient-local, keep last 1 (the current step for
    /// late joiners); rclpy's best-effort clock subscription matches it.
    Clock,
    /// Run-time commands from users: reliable, volatile, keep last 16.
    Command,
    /// /diagnostics: reliable, volatile, keep last 64.
    Diagnostics,
}

impl QosClass {
    /// Every class is reliable; this is (transient local?, keep-last depth),
    /// the one source of `profile` and `describe`.
    pub const fn spec(&self) -> (bool, usize) {
        match self {
            QosClass::Step => (true, ftc_params::validate::STEP_HISTORY_DEPTH),
            QosClass::Deliveries => (true, 1024),
            QosClass::Clock => (true, 1),
            QosClass::Command => (false, 16),
            QosClass::Diagnostics => (false, 64),
        }
    }

    /// The depth a reader of this class keeps when `writers` write the
    /// topic. DDS's keep-last depth is per instance and a suite topic has no
    /// key, so all its writers' samples share one history: a reader that
    /// joins late (a respawned relay) gets every writer's transient-local
    /// history in one burst, and keeping only `depth` of them evicted most
    /// before the application read any. A RustDDS writer holds up to
    /// [`WRITER_HISTORY_SLACK`] samples over its depth, and sends them too.
    /// A volatile writer sends nothing from before the match: what comes
    /// at once is what the writers publish together (a node: one
    /// /diagnostics array per period, one more at its end), so such a reader
    /// keeps [`VOLATILE_BURST_PER_WRITER`] per writer, at least its depth.
    pub const fn reader_depth(&self, writers: usize) -> usize {
        let w = if writers == 0 { 1 } else { writers };
        let (transient, depth) = self.spec();
        if transient {
            (depth + WRITER_HISTORY_SLACK) * w
        } else if VOLATILE_BURST_PER_WRITER * w > depth {
            VOLATILE_BURST_PER_WRITER * w
        } else {
            depth
        }
    }

    pub fn profile(&self) -> QosProfile {
        let (transient, depth) = self.spec();
        QosProfile::publisher_default()
            .reliability_reliable(WhenFull::Wait(Duration::from_millis(500)))
            .durability(if transient {
                Durability::TransientLocal
            } else {
                Durability::Volatile
            })
            .history(History::KeepLast { depth })
    }

    pub fn describe(&self) -> String {
        let (transient, depth) = self.spec();
        let durability = if transient {
            "transient local"
        } else {
            "volatile"
        };
        format!("reliable, {durability}, keep last {depth}")
    }
}

/// One topic of the graph.
#[derive(Debug, Clone, Copy)]
pub struct TopicSpec {
    /// Relative to the agent's namespace, or absolute.
    pub name: &'static str,
    /// `pkg/msg/Type`.
    pub ros_type: &'static str,
    pub qos: QosClass,
    pub publishers: &'static str,
    pub subscribers: &'static str,
    pub what: &'static str,
}

pub const OUTPUT: &str = "output";
pub const STATE: &str = "state";
pub const ESTIMATE: &str = "estimate";
pub const TRIGGER: &str = "trigger";
pub const PACKET: &str = "packet";
pub const CONTROL: &str = "control";
pub const PACKETS_IN: &str = "packets_in";
pub const CONTROL_IN: &str = "control_in";
pub const FAULT_INJECT: &str = "fault_inject";
pub const LINK_STATS: &str = "/netsim/link_stats";
pub const STEP_DONE: &str = "/ftc/step_done";
pub const STEP_CLOSED: &str = "/ftc/step_closed";
pub const READY: &str = "/ftc/ready";
/// Realtime: the wall-clock time of step 0 (the relay fixes it once every
/// node is READY).
pub const START_TIME: &str = "/ftc/start_time";
/// The relay's node (the lockstep step clock).
pub const NETSIM: &str = "/netsim";
pub const CLOCK: &str = "/clock";
pub const DIAGNOSTICS: &str = "/diagnostics";

/// The table (README "Topics").
pub const TOPICS: &[TopicSpec] = &[
    TopicSpec {
        name: OUTPUT,
        ros_type: "ftc_msgs/msg/AgentOutput",
        qos: QosClass::Step,
        publishers: "agent",
        subscribers: "observer, launcher",
        what: "y(k) and the u(k) applied",
    },
    TopicSpec {
        name: STATE,
        ros_type: "ftc_msgs/msg/AgentState",
        qos: QosClass::Step,
        publishers: "agent",
        subscribers: "launcher",
        what: "ground truth x(k), f_a(k), f_s(k)",
    },
    TopicSpec {
        name: ESTIMATE,
        ros_type: "ftc_msgs/msg/Estimate",
        qos: QosClass::Step,
        publishers: "observer",
        subscribers: "launcher",
        what: "x_hat, f_a_hat, f_s_hat, residual of step k",
    },
    TopicSpec {
        name: TRIGGER,
        ros_type: "ftc_msgs/msg/TriggerStatus",
        qos: QosClass::Step,
        publishers: "observer",
        subscribers: "launcher",
        what: "fired?, ||e||, threshold, sigma at step k",
    },
    TopicSpec {
        name: PACKET,
        ros_type: "ftc_msgs/msg/TriggerPacket",
        qos: QosClass::Step,
        publishers: "observer",
        subscribers: "netsim",
        what: "D(k), only when the trigger fires",
    },
    TopicSpec {
        name: CONTROL,
        ros_type: "ftc_msgs/msg/ControlSequence",
        qos: QosClass::Step,
        publishers: "controller",
        subscribers: "netsim",
        what: "U computed at step k (followers only)",
    },
    TopicSpec {
        name: PACKETS_IN,
        ros_type: "ftc_msgs/msg/PacketDelivery",
        qos: QosClass::Deliveries,
        publishers: "netsim",
        subscribers: "controller",
        what: "packets due at step k, after the link's delay (followers only)",
    },
    TopicSpec {
        name: CONTROL_IN,
        ros_type: "ftc_msgs/msg/ControlDelivery",
        qos: QosClass::Deliveries,
        publishers: "netsim",
        subscribers: "agent",
        what: "control sequences due at step k (followers only)",
    },
    TopicSpec {
        name: FAULT_INJECT,
        ros_type: "ftc_msgs/msg/FaultCommand",
        qos: QosClass::Command,
        publishers: "(users)",
        subscribers: "agent",
        what: "inject a fault at run time",
    },
    TopicSpec {
        name: LINK_STATS,
        ros_type: "ftc_msgs/msg/LinkStatsArray",
        qos: QosClass::Step,
        publishers: "netsim",
        subscribers: "launcher",
        what: "per-link counters and delay histograms",
    },
    TopicSpec {
        name: STEP_DONE,
        ros_type: "ftc_msgs/msg/StepDone",
        qos: QosClass::Step,
        publishers: "observers, controllers; launcher (lockstep)",
        subscribers: "netsim",
        what: "lockstep: node finished step k, with the packets it sent; the launcher: it has every row up to k (realtime: the writers stay, nothing is sent: the relay closes steps on its timer)",
    },
    TopicSpec {
        name: STEP_CLOSED,
        ros_type: "ftc_msgs/msg/StepDone",
        qos: QosClass::Step,
        publishers: "netsim",
        subscribers: "launcher",
        what: "lockstep: every node has finished step k",
    },
    TopicSpec {
        name: READY,
        ros_type: "ftc_msgs/msg/StepDone",
        qos: QosClass::Step,
        publishers: "every node; launcher (realtime)",
        subscribers: "launcher, netsim",
        what: "a node is up (step = READY); realtime: the launcher's collector too, once its row readers are matched (the relay waits for it)",
    },
    TopicSpec {
        name: START_TIME,
        ros_type: "rosgraph_msgs/msg/Clock",
        qos: QosClass::Clock,
        publishers: "netsim (realtime)",
        subscribers: "agents, launcher (realtime)",
        what: "realtime: the wall-clock time of step 0, fixed once every node is READY",
    },
    TopicSpec {
        name: CLOCK,
        ros_type: "rosgraph_msgs/msg/Clock",
        qos: QosClass::Clock,
        publishers: "netsim",
        subscribers: "leader agent (lockstep); agents and netsim with use_sim_time",
        what: "sim time k * sample_time",
    },
    TopicSpec {
        name: DIAGNOSTICS,
        ros_type: "diagnostic_msgs/msg/DiagnosticArray",
        qos: QosClass::Diagnostics,
        publishers: "every node",
        subscribers: "launcher",
        what: "health and counters",
    },
];

/// The README's topic table, in Markdown.
pub fn markdown_table() -> String {
    let mut s = String::from("| topic | type | QoS | published by | subscribed by | content |\n|---|---|---|---|---|---|\n");
    for t in TOPICS {
        let name = if t.name.starts_with('/') {
            t.name.to_string()
        } else {
            format!("/<agent>/{}", t.name)
        };
        s += &format!(
            "| `{}` | `{}` | {} | {} | {} | {} |\n",
            name,
            t.ros_type,
            t.qos.describe(),
            t.publishers,
            t.subscribers,
            t.what
        );
    }
    s += "| `/rosout` | `rcl_interfaces/msg/Log` | ros2-client's rosout QoS | every node, launcher | | logs |\n";
    s += "| `/parameter_events` | `rcl_interfaces/msg/ParameterEvent` | ros2-client's parameter-events QoS | every node, launcher | | parameter declarations and changes |\n";
    s
}
