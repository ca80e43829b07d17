//! A node on ros2-client: creation with its declared parameters, typed
//! publishers and subscriptions by suite topic name (resolved in the node's
//! namespace and remapped), `/diagnostics`, `/ftc/step_done`, logging to
//! `/rosout`, and run-time parameter changes as a stream.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use ftc_msgs::diagnostic_msgs::DiagnosticArray;
use ftc_msgs::ftc_msgs::StepDone;
use ftc_msgs::std_msgs::Header;
use ftc_msgs::RosMsg;
use ftc_params::ParamValue;
use ros2_client::rosout::RosoutRaw;
use ros2_client::{
    Context, Name, Node, NodeName, NodeOptions, ParameterValue, Publisher, Subscription,
};
use tokio::sync::mpsc;

use crate::bus::{Pub, Sub};
use crate::diag::Counters;
use crate::names;
use crate::setup::{Mode, NodeSetup};
use crate::topics::{QosClass, DIAGNOSTICS, READY, STEP_DONE};

/// `to_ros` and `from_ros` from one table of the variants that match.
macro_rules! param_conversions {
    ($($ours:ident <=> $ros:ident),* $(,)?) => {
        /// ROS 2 parameter value of a scenario value.
        pub fn to_ros(v: &ParamValue) -> ParameterValue {
            match v {
                $(ParamValue::$ours(x) => ParameterValue::$ros(x.clone()),)*
            }
        }

        /// A scenario value of a ROS 2 parameter value (a run-time change).
        pub fn from_ros(v: &ParameterValue) -> ParamValue {
            match v {
                $(ParameterValue::$ros(x) => ParamValue::$ours(x.clone()),)*
                other => ParamValue::String(format!("{other:?}")),
            }
        }
    };
}

param_conversions! {
    Bool <=> Boolean,
    Integer <=> Integer,
    Double <=> Double,
    String <=> String,
    BoolArray <=> BooleanArray,
    IntegerArray <=> IntegerArray,
    DoubleArray <=> DoubleArray,
    StringArray <=> StringArray,
}

/// A number from a ROS 2 parameter value (integers accepted).
pub fn as_f64(v: &ParameterValue) -> Option<f64> {
    match v {
        ParameterValue::Double(d) => Some(*d),
        ParameterValue::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

/// Checks a run-time change of a parameter the node allows to change.
pub type Validator = fn(&str, &ParameterValue) -> Result<(), String>;

/// The options every node of the suite starts from (the suite's nodes,
/// the launcher's collector, the benchmark's nodes): the nodes read
/// /clock themselves (as rosgraph_msgs/Clock) where they need it, so
/// ros2-client's own reader would be one more reader of every /clock
/// sample per node; nor do they read the ROS graph (ros_discovery_info):
/// with one reader per node, every node list a participant publishes
/// went to each of its nodes (in a container of 195 nodes, 43 KB to each
/// of 195 readers, repaired for the whole run; ros2-client patch 05).
pub fn suite_node_options() -> NodeOptions {
    NodeOptions::new()
        .sim_time_reader(false)
        .discovery_info_reader(false)
}

pub struct NodeHost {
    pub node: Node,
    pub setup: NodeSetup,
    pub counters: Counters,
    pub sample_ns: u64,
    params_rx: mpsc::UnboundedReceiver<(String, ParameterValue)>,
    diag_pub: Pub<DiagnosticArray>,
    /// Only observers and controllers report finished steps.
    done_pub: Option<Pub<StepDone>>,
    ready_pub: Pub<StepDone>,
    fqn: String,
    /// `setup.frame_id()`, made once: every message's header carries it.
    frame_id: String,
}

impl NodeHost {
    /// Creates the node: every parameter that applies to it is declared;
    /// the names in `settable` may be changed at run time (checked by
    /// `validate`), every other set is refused as read-only.
    pub fn new(
        ctx: &Context,
        setup: &NodeSetup,
        settable: &'static [&'static str],
        validate: Validator,
    ) -> Result<NodeHost, String> {
        let node_name = NodeName::new(&setup.namespace, &setup.name)
            .map_err(|e| format!("bad node name {}: {e}", setup.fqn()))?;
        let (tx, params_rx) = mpsc::unbounded_channel();
        let live = Arc::new(AtomicBool::new(false));
        let live_v = live.clone();
        let mut opts = suite_node_options()
            .enable_rosout(true)
            .parameter_validator(Box::new(move |name, value| {
                if !live_v.load(Ordering::SeqCst) {
                    return Ok(()); // declaration of the initial values
                }
                if name == "use_sim_time" {
                    return Err(
                        "use_sim_time is fixed at start-up (give -p use_sim_time:=true)"
                            .to_string(),
                    );
                }
                if !settable.contains(&name) {
                    return Err(format!(
                        "parameter '{name}' is read-only at run time; settable here: {}",
                        if settable.is_empty() {
                            "none".to_string()
                        } else {
                            settable.join(", ")
                        }
                    ));
                }
                validate(name, value)
            }))
            .parameter_set_action(Box::new(move |name, value| {
                let _ = tx.send((name.to_string(), value.clone()));
                Ok(())
            }));
        // Every parameter but the run token, which no parameter service
        // may give away.
        let mut declared: Vec<(String, ParameterValue)> = setup
            .params
            .iter()
            .filter(|(k, _)| k.as_str() != crate::setup::RUN_TOKEN)
            .map(|(k, v)| (k.clone(), to_ros(v)))
            .collect();
        let defaults = [
            (
                "mode",
                ParameterValue::String(setup.mode.name().to_string()),
            ),
            ("period_ms", ParameterValue::Double(setup.period_ms)),
        ];
        for (k, v) in defaults {
            if !declared.iter().any(|(n, _)| n == k) {
                declared.push((k.to_string(), v));
            }
        }
        if let Some(a) = setup.agent {
            if !declared.iter().any(|(n, _)| n == "agent") {
                declared.push(("agent".to_string(), ParameterValue::Integer(a as i64)));
            }
        }
        for (k, v) in declared {
            // DescribeParameters tells which ones can change at run time.
            if !settable.contains(&k.as_str()) {
                opts = opts.read_only_parameter(&k);
            }
            opts = opts.declare_parameter(&k, v);
        }
        opts = opts.read_only_parameter("use_sim_time");
        let mut node = ctx
            .new_node(node_name, opts)
            .map_err(|e| format!("cannot create node {}: {e:?}", setup.fqn()))?;
        // Drain the initial declarations from the change stream.
        live.store(true, Ordering::SeqCst);
        let mut params_rx = params_rx;
        while params_rx.try_recv().is_ok() {}
        let diag_pub = make_pub::<DiagnosticArray>(&mut node, DIAGNOSTICS, QosClass::Diagnostics)?;
        let done_pub = match setup.role {
            crate::setup::Role::Observer | crate::setup::Role::Controller => {
                Some(make_pub::<StepDone>(&mut node, STEP_DONE, QosClass::Step)?)
            }
            _ => None,
        };
        let ready_pub = make_pub::<StepDone>(&mut node, READY, QosClass::Step)?;
        let spinner = node
            .spinner()
            .map_err(|e| format!("cannot start the spinner: {e:?}"))?;
        tokio::spawn(async move {
            if let Err(e) = spinner.spin().await {
                log::error!("spinner stopped: {e:?}");
            }
        });
        Ok(NodeHost {
            fqn: setup.fqn(),
            frame_id: setup.frame_id(),
            sample_ns: crate::sample_ns(setup.scenario.sample_time),
            node,
            setup: setup.clone(),
            counters: Counters::default(),
            params_rx,
            diag_pub,
            done_pub,
            ready_pub,
        })
    }

    pub fn fqn(&self) -> &str {
        &self.fqn
    }

    /// The resolved, remapped name of a suite topic.
    pub fn topic_name(&self, name: &str) -> String {
        names::resolve(
            name,
            &self.setup.namespace,
            &self.setup.name,
            &self.setup.remaps,
        )
    }

    /// A publisher on a suite topic (name resolved in this node's namespace).
    pub fn publisher<M: RosMsg>(&mut self, name: &str, qos: QosClass) -> Result<Pub<M>, String> {
        let full = self.topic_name(name);
        make_pub(&mut self.node, &full, qos)
    }

    pub fn subscription<M: RosMsg>(&mut self, name: &str, qos: QosClass) -> Result<Sub<M>, String> {
        let full = self.topic_name(name);
        make_sub(&mut self.node, &full, qos)
    }

    /// A subscription to a topic that `writers` nodes write (e.g.
    /// /ftc/step_done): its reader keeps every writer's history
    /// ([`QosClass::reader_depth`]).
    pub fn subscription_of<M: RosMsg>(
        &mut self,
        name: &str,
        qos: QosClass,
        writers: usize,
    ) -> Result<Sub<M>, String> {
        let full = self.topic_name(name);
        make_sub_keeping(&mut self.node, &full, qos, qos.reader_depth(writers))
    }

    /// The header of this node's message of step k.
    pub fn header(&self, step: u64) -> Header {
        Header::of_step(step, self.sample_ns, &self.frame_id)
    }

    /// Publishes and counts; a failure is logged and counted, never fatal.
    pub fn publish<M: RosMsg>(&mut self, p: &Pub<M>, m: M) {
        p.publish(&self.node, &mut self.counters, m);
    }

    /// Lockstep: this node is done with step k, having sent `sent`
    /// messages on the relay's inputs (observers and controllers).
    /// In realtime nobody waits for it (the relay closes each step on its
    /// timer), so it is not sent: a third of a follower's messages per
    /// step, and two per follower per step that the relay would read.
    /// The progress stays on `/diagnostics` (`last_step`).
    pub fn step_done(&mut self, step: u64, sent: u32) {
        let lockstep = self.setup.mode != Mode::Realtime;
        if let Some(p) = self.done_pub.as_ref().filter(|_| lockstep) {
            let m = StepDone {
                header: self.header(step),
                node: self.fqn.clone(),
                step,
                sent,
            };
            p.publish(&self.node, &mut self.counters, m);
        }
        self.counters.last_step = Some(step);
    }

    /// This node is up, subscribed and ready for step 0 (on /ftc/ready).
    pub fn ready(&mut self) {
        let m = StepDone {
            header: self.header(0),
            node: self.fqn.clone(),
            step: StepDone::READY,
            sent: 0,
        };
        self.ready_pub.publish(&self.node, &mut self.counters, m);
    }

    /// Periodic work: diagnostics, and READY again until the first step
    /// (so a reader that matched late, or a lost sample, cannot stall the start).
    pub fn tick(&mut self) {
        if self.counters.last_step.is_none() {
            self.ready();
        }
        self.publish_diagnostics();
    }

    pub fn publish_diagnostics(&mut self) {
        let step = self.counters.last_step.unwrap_or(0);
        let arr = self
            .counters
            .array(self.header(step), &self.fqn, &self.frame_id);
        self.diag_pub.publish(&self.node, &mut self.counters, arr);
    }

    /// Publishes `c` (a state machine's counters with the transport's) as
    /// this node's status on /diagnostics.
    pub fn publish_counters(&mut self, c: &Counters) {
        let step = c.last_step.unwrap_or(0);
        let arr = c.array(self.header(step), &self.fqn, &self.frame_id);
        self.diag_pub.publish(&self.node, &mut self.counters, arr);
    }

    /// Run-time parameter changes, already validated.
    pub async fn next_param(&mut self) -> Option<(String, ParameterValue)> {
        self.params_rx.recv().await
    }

    pub fn try_param(&mut self) -> Option<(String, ParameterValue)> {
        self.params_rx.try_recv().ok()
    }

    /// The logger name rcl gives this node: the namespace with dots, then
    /// the node name (`follower_1.agent`, `netsim`).
    pub fn logger_name(&self) -> String {
        logger_name(&self.fqn)
    }

    /// Logs to stderr (env_logger) and /rosout.
    pub fn log(&self, level: log::Level, msg: &str) {
        log::log!(level, "[{}] {msg}", self.fqn);
        let l = match level {
            log::Level::Error => ros2_client::ros2::LogLevel::Error,
            log::Level::Warn => ros2_client::ros2::LogLevel::Warn,
            log::Level::Info => ros2_client::ros2::LogLevel::Info,
            _ => ros2_client::ros2::LogLevel::Debug,
        };
        self.node.rosout_raw(
            ros2_client::builtin_interfaces::Time::now(),
            l,
            &self.logger_name(),
            msg,
            file!(),
            "ftc",
            line!(),
        );
    }
}

/// rcl's logger name of a node's full name: `/follower_1/agent` ->
/// `follower_1.agent`.
pub fn logger_name(fqn: &str) -> String {
    fqn.trim_start_matches('/').replace('/', ".")
}

/// Publishes and counts under `messages_out` (failures under `publish_errors`).
pub fn publish_counted<M: RosMsg>(counters: &mut Counters, who: &str, p: &Publisher<M>, m: M) {
    match p.publish(m) {
        Ok(()) => counters.message_out(),
        Err(e) => {
            counters.inc("publish_errors");
            log::warn!("{who}: publish failed: {e:?}");
        }
    }
}

/// Publisher on an absolute or relative topic name (relative names are
/// resolved against the node's namespace by ros2-client; the suite passes
/// absolute names).
pub fn create_publisher<M: RosMsg>(
    node: &mut Node,
    full: &str,
    qos: QosClass,
) -> Result<Publisher<M>, String> {
    let topic = create_topic::<M>(node, full, qos)?;
    node.create_publisher::<M>(&topic, None)
        .map_err(|e| format!("cannot publish {full}: {e:?}"))
}

pub fn create_subscription<M: RosMsg>(
    node: &mut Node,
    full: &str,
    qos: QosClass,
) -> Result<Subscription<M>, String> {
    subscription_keeping(node, full, qos, None)
}

/// A subscription whose reader keeps the last `depth` samples instead of
/// `qos`'s depth.
pub fn create_subscription_keeping<M: RosMsg>(
    node: &mut Node,
    full: &str,
    qos: QosClass,
    depth: usize,
) -> Result<Subscription<M>, String> {
    subscription_keeping(node, full, qos, Some(depth))
}

/// A subscription with `qos`'s profile, or one keeping the last `depth`
/// samples instead.
fn subscription_keeping<M: RosMsg>(
    node: &mut Node,
    full: &str,
    qos: QosClass,
    depth: Option<usize>,
) -> Result<Subscription<M>, String> {
    let topic = create_topic::<M>(node, full, qos)?;
    let profile = depth.map(|depth| {
        qos.profile()
            .history(ros2_client::qos::History::KeepLast { depth })
    });
    node.create_subscription::<M>(&topic, profile)
        .map_err(|e| format!("cannot subscribe to {full}: {e:?}"))
}

/// A subscription whose DDS reader keeps the last `depth` samples instead
/// of `qos`'s (a reader that may fall behind its writers for a while, e.g.
/// the launcher's collector in realtime); on the bus as [`make_sub`].
pub fn make_sub_keeping<M: RosMsg>(
    node: &mut Node,
    full: &str,
    qos: QosClass,
    depth: usize,
) -> Result<Sub<M>, String> {
    Sub::new(
        || subscription_keeping(node, full, qos, Some(depth)),
        full,
        qos,
    )
}

/// The DDS topic of `full`, of `M`'s type, with `qos`'s profile.
fn create_topic<M: RosMsg>(
    node: &mut Node,
    full: &str,
    qos: QosClass,
) -> Result<ros2_client::dds::rustdds::Topic, String> {
    let name = Name::parse(full).map_err(|e| format!("bad topic name {full}: {e}"))?;
    node.create_topic(&name, M::type_name(), &qos.profile())
        .map_err(|e| format!("cannot create topic {full}: {e:?}"))
}

/// A publisher on a suite topic: DDS, and the bus in a container.
pub fn make_pub<M: RosMsg>(node: &mut Node, full: &str, qos: QosClass) -> Result<Pub<M>, String> {
    Ok(Pub::new(create_publisher(node, full, qos)?, full, qos))
}

/// A subscription to a suite topic: the bus in a container, else DDS.
pub fn make_sub<M: RosMsg>(node: &mut Node, full: &str, qos: QosClass) -> Result<Sub<M>, String> {
    Sub::new(|| create_subscription(node, full, qos), full, qos)
}

#[cfg(test)]
mod tests {
    use super::logger_name;

    #[test]
    fn logger_names_are_rcls() {
        assert_eq!(logger_name("/follower_1/agent"), "follower_1.agent");
        assert_eq!(logger_name("/netsim"), "netsim");
        assert_eq!(logger_name("/a/b/c"), "a.b.c");
    }
}
