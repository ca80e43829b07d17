//! The recorder as a ROS 2 node (`/recorder`). It records the suite's
//! topics by default, or the topics in `record_topics` (string array)
//! and/or those matching `record_regex`, of any type (it reads raw CDR, so
//! types that are not the suite's, e.g. std_msgs/String from rclpy, are
//! recorded too), into the bag directory `output_dir`. New topics are
//! picked up as they are discovered. SIGINT or SIGTERM: it drains what is
//! still arriving, closes the bag and exits.

use std::collections::BTreeSet;
use std::time::Duration;

use ftc_params::{agent_namespace, ParamValue};
use ftc_rosnode::run::{stopped, NodeFuture};
use ftc_rosnode::setup::NodeSetup;
use ftc_rosnode::topics;
use ftc_rosnode::NodeHost;
use futures::stream::{SelectAll, StreamExt};
use ros2_client::Context;
use rustdds::no_key::{Decode, DefaultDecoder, DeserializerAdapter};
use rustdds::policy::{Durability, History, Reliability};
use rustdds::{QosPolicyBuilder, RepresentationIdentifier, TopicKind};
use tokio::sync::watch;

use crate::{BagWriter, QosProfileInfo, TopicInfo};

/// A sample as it came over the wire: encapsulation header + CDR body.
pub struct Raw(pub Vec<u8>);

/// Deserializer adapter that keeps the bytes.
pub struct RawAdapter;

#[derive(Clone)]
pub struct RawDecoder;

impl DeserializerAdapter<Raw> for RawAdapter {
    type Error = std::io::Error;
    type Decoded = Raw;
    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &[
            RepresentationIdentifier::CDR_LE,
            RepresentationIdentifier::CDR_BE,
        ]
    }
    fn transform_decoded(d: Raw) -> Raw {
        d
    }
}

impl DefaultDecoder<Raw> for RawAdapter {
    type Decoder = RawDecoder;
    const DECODER: RawDecoder = RawDecoder;
}

impl<'de> Decode<'de, Raw> for RawDecoder {
    type Error = std::io::Error;
    fn decode_bytes(
        self,
        input: &'de [u8],
        encoding: RepresentationIdentifier,
    ) -> Result<Raw, Self::Error> {
        let mut v = Vec::with_capacity(input.len() + 4);
        v.extend_from_slice(&encoding.to_bytes());
        v.extend_from_slice(&[0, 0]);
        v.extend_from_slice(input);
        Ok(Raw(v))
    }
}

/// `pkg::msg::dds_::Type_` -> `pkg/msg/Type`.
pub fn ros_type_of_dds(dds: &str) -> Option<String> {
    let (pkg, rest) = dds.split_once("::msg::dds_::")?;
    Some(format!("{pkg}/msg/{}", rest.strip_suffix('_')?))
}

/// `rt/a/b` -> `/a/b` (other prefixes are not topics).
pub fn ros_topic_of_dds(dds: &str) -> Option<String> {
    dds.strip_prefix("rt/").map(|t| format!("/{t}"))
}

/// The suite's topics for a scenario (what the recorder records by default).
pub fn suite_topics(agents: usize) -> Vec<String> {
    let mut out = Vec::new();
    for i in 0..agents {
        let ns = agent_namespace(i);
        for t in [
            topics::OUTPUT,
            topics::STATE,
            topics::ESTIMATE,
            topics::TRIGGER,
            topics::PACKET,
            topics::FAULT_INJECT,
        ] {
            out.push(format!("{ns}/{t}"));
        }
        if i > 0 {
            for t in [topics::CONTROL, topics::PACKETS_IN, topics::CONTROL_IN] {
                out.push(format!("{ns}/{t}"));
            }
        }
    }
    for t in [
        topics::LINK_STATS,
        topics::STEP_DONE,
        topics::STEP_CLOSED,
        topics::READY,
        topics::CLOCK,
        topics::DIAGNOSTICS,
        "/rosout",
    ] {
        out.push(t.to_string());
    }
    out
}

pub fn run(ctx: Context, setup: NodeSetup, stop: watch::Receiver<bool>) -> NodeFuture {
    Box::pin(run_recorder(ctx, setup, stop))
}

fn wall_ns() -> u64 {
    ftc_rosnode::time::wall_ns()
}

pub type RawStream<'a> =
    std::pin::Pin<Box<dyn futures::Stream<Item = (String, Option<(Vec<u8>, u64)>)> + 'a>>;

async fn run_recorder(
    ctx: Context,
    setup: NodeSetup,
    mut stop: watch::Receiver<bool>,
) -> Result<(), String> {
    let RecordOptions {
        dir,
        wanted,
        regex,
        segment_ns,
    } = read_options(&setup)?;
    let mut bag = BagWriter::create(&dir, segment_ns)?;
    let resumed_until = bag.resumed_until();
    let mut host = NodeHost::new(&ctx, &setup, &[], |_, _| Ok(()))?;
    let dp = ctx.domain_participant();
    let subscriber = dp
        .create_subscriber(&QosPolicyBuilder::new().build())
        .map_err(|e| format!("cannot create a DDS subscriber: {e:?}"))?;
    // Readers live here; their streams borrow them, so they are leaked for
    // the node's lifetime (a recorder creates a bounded number of them).
    let mut streams: SelectAll<RawStream<'static>> = SelectAll::new();
    let mut subscribed: BTreeSet<String> = BTreeSet::new();
    let mut discovery = tokio::time::interval(Duration::from_millis(200));
    let mut diag = tokio::time::interval(setup.diagnostics_period());
    // The suite's topics are known: read them from the start (before their
    // writers exist), so nothing published after READY can be missed.
    subscribe_suite_topics(
        &dp,
        &subscriber,
        &wanted,
        &mut streams,
        &mut bag,
        &mut subscribed,
    )?;
    let mut announced_ready = false;
    let mut stopping: Option<tokio::time::Instant> = None;
    let mut last_message = tokio::time::Instant::now();

    loop {
        tokio::select! {
            Some((topic, item)) = streams.next(), if !streams.is_empty() => {
                if let Some((bytes, publish_ns)) = item {
                    // The live view hosted beside the recorder reads it here.
                    crate::tap::offer(&topic, &bytes, publish_ns);
                    let now = wall_ns();
                    if publish_ns > 0 && resumed_until.is_some_and(|t| publish_ns <= t) {
                        host.counters.inc("already_recorded");
                        continue;
                    }
                    bag.write(&topic, now, if publish_ns > 0 { publish_ns } else { now }, &bytes)?;
                    host.counters.inc("messages_in");
                    last_message = tokio::time::Instant::now();
                } else {
                    host.counters.reject("undecodable");
                }
            },
            _ = discovery.tick() => {
                subscribe_discovered(&dp, &subscriber, &wanted, regex.as_ref(), &mut streams, &mut bag, &mut subscribed);
                // Ready once every requested suite topic has a reader (regex-only: at once).
                if !announced_ready && (wanted.iter().all(|t| subscribed.contains(t)) || wanted.is_empty()) {
                    announced_ready = true;
                    host.ready();
                }
                bag.tick(wall_ns())?;
                if let Some(t) = stopping {
                    if tokio::time::Instant::now() >= t || last_message.elapsed() > Duration::from_millis(1000) {
                        break;
                    }
                }
            },
            _ = diag.tick() => {
                if !announced_ready {
                    host.tick();
                } else {
                    host.counters.add("recorded", bag.message_count().saturating_sub(host.counters.get("recorded")));
                    host.publish_diagnostics();
                }
            },
            _ = stopped(&mut stop), if stopping.is_none() => {
                // Drain what is still arriving: until 1 s without a message, at most 5 s.
                stopping = Some(tokio::time::Instant::now() + Duration::from_secs(5));
            },
        }
    }
    bag.finish()?;
    host.log(
        log::Level::Info,
        &format!(
            "bag closed: {} messages in {}",
            bag.message_count(),
            dir.display()
        ),
    );
    Ok(())
}

/// What the recorder records, and where.
struct RecordOptions {
    dir: std::path::PathBuf,
    /// Topics recorded by name (the suite's by default).
    wanted: BTreeSet<String>,
    regex: Option<regex::Regex>,
    segment_ns: u64,
}

/// `output_dir`, `record_topics`, `record_regex` and `segment_ms`.
fn read_options(setup: &NodeSetup) -> Result<RecordOptions, String> {
    let dir =
        match setup.params.get("output_dir") {
            Some(ParamValue::String(s)) if !s.is_empty() => std::path::PathBuf::from(s),
            _ => return Err(
                "parameter 'output_dir' is missing; give the bag directory (-p output_dir:=DIR)"
                    .into(),
            ),
        };
    let mut wanted: BTreeSet<String> = match setup.params.get("record_topics") {
        Some(ParamValue::StringArray(v)) => v.iter().cloned().collect(),
        Some(ParamValue::String(s)) if !s.is_empty() => BTreeSet::from([s.clone()]),
        _ => BTreeSet::new(),
    };
    let regex = match setup.params.get("record_regex") {
        Some(ParamValue::String(s)) if !s.is_empty() => {
            Some(regex::Regex::new(s).map_err(|e| {
                format!("parameter 'record_regex': '{s}' is not a regular expression: {e}")
            })?)
        }
        _ => None,
    };
    if wanted.is_empty() && regex.is_none() {
        wanted = suite_topics(setup.scenario.dims.agents())
            .into_iter()
            .collect();
    }
    let segment_ns = match setup.params.get("segment_ms") {
        Some(ParamValue::Integer(i)) if *i > 0 => *i as u64 * 1_000_000,
        Some(ParamValue::Double(d)) if *d > 0.0 => (*d * 1e6) as u64,
        _ => 1_000_000_000,
    };
    Ok(RecordOptions {
        dir,
        wanted,
        regex,
        segment_ns,
    })
}

/// Subscribes to the suite's topics among `wanted` (through the bus in a
/// container), whether or not their writers exist yet.
fn subscribe_suite_topics(
    dp: &rustdds::DomainParticipant,
    subscriber: &rustdds::Subscriber,
    wanted: &BTreeSet<String>,
    streams: &mut SelectAll<RawStream<'static>>,
    bag: &mut BagWriter,
    subscribed: &mut BTreeSet<String>,
) -> Result<(), String> {
    for name in wanted.clone() {
        if let Some((ros_type, qos)) = suite_topic(&name) {
            // In a container the suite's messages come through the bus.
            let via_bus = if ftc_rosnode::bus::enabled_for(&name) {
                bus_stream(&name, &ros_type)
            } else {
                None
            };
            match via_bus {
                Some(st) => streams.push(st),
                None => {
                    let dds_type = dds_type_of_ros(&ros_type);
                    let reader = raw_reader(dp, subscriber, &name, &dds_type, qos)?;
                    streams.push(raw_stream(reader, &name));
                }
            }
            bag.add_topic(TopicInfo {
                name: name.clone(),
                ros_type,
                qos,
            });
            subscribed.insert(name);
        }
    }
    Ok(())
}

/// Subscribes to the discovered topics that are wanted and not yet read.
fn subscribe_discovered(
    dp: &rustdds::DomainParticipant,
    subscriber: &rustdds::Subscriber,
    wanted: &BTreeSet<String>,
    regex: Option<&regex::Regex>,
    streams: &mut SelectAll<RawStream<'static>>,
    bag: &mut BagWriter,
    subscribed: &mut BTreeSet<String>,
) {
    for t in dp.discovered_topics() {
        let data = &t.topic_data;
        let (Some(name), Some(ty)) = (
            ros_topic_of_dds(&data.name),
            ros_type_of_dds(&data.type_name),
        ) else {
            continue;
        };
        if subscribed.contains(&name) {
            continue;
        }
        let want = wanted.contains(&name) || regex.is_some_and(|r| r.is_match(&name));
        if !want {
            continue;
        }
        // A ros2-client node outside the suite may read /clock typed builtin_interfaces/Time: record the ROS one.
        if name == topics::CLOCK && ty != "rosgraph_msgs/msg/Clock" {
            continue;
        }
        let reliable = matches!(data.reliability, Some(Reliability::Reliable { .. }));
        let tl = matches!(data.durability, Some(Durability::TransientLocal));
        let qos = QosProfileInfo {
            reliable,
            transient_local: tl,
            depth: 64,
        };
        match raw_reader(dp, subscriber, &name, &data.type_name, qos) {
            Ok(r) => streams.push(raw_stream(r, &name)),
            Err(e) => {
                log::warn!("{e}");
                continue;
            }
        }
        bag.add_topic(TopicInfo {
            name: name.clone(),
            ros_type: ty,
            qos,
        });
        subscribed.insert(name);
    }
}

/// `pkg/msg/Type` -> `pkg::msg::dds_::Type_`.
pub fn dds_type_of_ros(ros: &str) -> String {
    match ros.split_once("/msg/") {
        Some((pkg, ty)) => format!("{pkg}::msg::dds_::{ty}_"),
        None => ros.to_string(),
    }
}

/// Type and QoS of one of the suite's topics (by full name), from the
/// topic table; /rosout as ros2-client publishes it.
pub fn suite_topic(name: &str) -> Option<(String, QosProfileInfo)> {
    use ftc_rosnode::topics::{QosClass, TOPICS};
    if name == "/rosout" {
        return Some((
            "rcl_interfaces/msg/Log".into(),
            QosProfileInfo {
                reliable: true,
                transient_local: false,
                depth: 64,
            },
        ));
    }
    let spec = TOPICS.iter().find(|t| {
        if t.name.starts_with('/') {
            t.name == name
        } else {
            name.rsplit_once('/')
                .is_some_and(|(_, last)| last == t.name)
        }
    })?;
    let (tl, depth) = match spec.qos {
        QosClass::Step => (true, 64),
        QosClass::Deliveries => (true, 1024),
        QosClass::Clock => (true, 1),
        QosClass::Command => (false, 16),
        QosClass::Diagnostics => (false, 64),
    };
    Some((
        spec.ros_type.to_string(),
        QosProfileInfo {
            reliable: true,
            transient_local: tl,
            depth,
        },
    ))
}

/// A raw DDS reader (what [`raw_reader`] creates).
pub type RawReader = rustdds::no_key::SimpleDataReader<Raw, RawAdapter>;

/// `reader` (from [`raw_reader`]) as a stream of (topic, (bytes, publish
/// time)) of topic `name`. The reader lives as long as the process.
pub fn raw_stream(reader: RawReader, name: &str) -> RawStream<'static> {
    let reader: &'static RawReader = Box::leak(Box::new(reader));
    raw_items(reader, name)
}

/// A raw reader of `name` (ROS name) with DDS type `dds_type` (dropped, it
/// leaves the topic).
pub fn raw_reader(
    dp: &rustdds::DomainParticipant,
    subscriber: &rustdds::Subscriber,
    name: &str,
    dds_type: &str,
    qos: QosProfileInfo,
) -> Result<RawReader, String> {
    let mut qb = QosPolicyBuilder::new().history(History::KeepLast { depth: 1024 });
    qb = if qos.reliable {
        qb.reliability(Reliability::Reliable {
            max_blocking_time: rustdds::Duration::from_millis(100),
        })
    } else {
        qb.reliability(Reliability::BestEffort)
    };
    qb = qb.durability(if qos.transient_local {
        Durability::TransientLocal
    } else {
        Durability::Volatile
    });
    let q = qb.build();
    let dds_name = format!("rt{name}");
    let topic = dp
        .create_topic(dds_name, dds_type.to_string(), &q, TopicKind::NoKey)
        .map_err(|e| format!("cannot record {name}: {e:?}"))?;
    subscriber
        .create_simple_datareader_no_key::<Raw, RawAdapter>(&topic, Some(q))
        .map_err(|e| format!("cannot record {name}: {e:?}"))
}

/// The samples of `reader` as (topic `name`, (bytes, publish time)).
pub fn raw_items<'a>(reader: &'a RawReader, name: &str) -> RawStream<'a> {
    let tname = name.to_string();
    let s = reader.as_async_stream().map(move |r| {
        let item = r.ok().map(|dcc| {
            let publish = dcc.write_options.source_timestamp().map_or(0, |t| {
                let ticks = t.to_ticks();
                (ticks >> 32) * 1_000_000_000 + (((ticks & 0xFFFF_FFFF) * 1_000_000_000) >> 32)
            });
            (dcc.sample.0, publish)
        });
        (tname.clone(), item)
    });
    Box::pin(s)
}

/// A suite topic from the container's bus, serialized to CDR as DDS would
/// carry it (the suite's own serializer: same bytes). The stream owns its
/// subscription: dropped, it leaves the bus.
pub fn bus_stream(name: &str, ros_type: &str) -> Option<RawStream<'static>> {
    use ftc_msgs::{diagnostic_msgs, ftc_msgs as m, rosgraph_msgs};
    use ftc_rosnode::topics::TOPICS;
    let qos = TOPICS
        .iter()
        .find(|t| {
            t.ros_type == ros_type && (t.name == name || name.ends_with(&format!("/{}", t.name)))
        })?
        .qos;
    macro_rules! typed {
        ($($n:literal => $t:ty),* $(,)?) => {
            match ros_type {
                $($n => Some(typed::<$t>(name, qos)),)*
                _ => None,
            }
        };
    }
    typed!(
        "ftc_msgs/msg/AgentOutput" => m::AgentOutput,
        "ftc_msgs/msg/AgentState" => m::AgentState,
        "ftc_msgs/msg/Estimate" => m::Estimate,
        "ftc_msgs/msg/TriggerPacket" => m::TriggerPacket,
        "ftc_msgs/msg/TriggerStatus" => m::TriggerStatus,
        "ftc_msgs/msg/ControlSequence" => m::ControlSequence,
        "ftc_msgs/msg/PacketDelivery" => m::PacketDelivery,
        "ftc_msgs/msg/ControlDelivery" => m::ControlDelivery,
        "ftc_msgs/msg/LinkStatsArray" => m::LinkStatsArray,
        "ftc_msgs/msg/StepDone" => m::StepDone,
        "rosgraph_msgs/msg/Clock" => rosgraph_msgs::Clock,
        "diagnostic_msgs/msg/DiagnosticArray" => diagnostic_msgs::DiagnosticArray,
    )
}

fn typed<M: ftc_msgs::RosMsg>(
    name: &str,
    qos: ftc_rosnode::topics::QosClass,
) -> RawStream<'static> {
    let sub = ftc_rosnode::bus::Sub::<M>::new(|| Err("not on DDS".to_string()), name, qos)
        .expect("bus subscription");
    let tname = name.to_string();
    let items = sub.into_local_stream().expect("a bus topic").map(move |m| {
        let mut v = vec![0x00, 0x01, 0x00, 0x00];
        let item = rustdds::cdr_encoding::to_vec::<M, byteorder::LittleEndian>(&m)
            .ok()
            .map(|b| {
                v.extend(b);
                (v, 0)
            });
        (tname.clone(), item)
    });
    Box::pin(items)
}
