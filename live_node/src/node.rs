//! The live view as a ROS 2 node (`/foxglove`): a WebSocket server on
//! `live_address` (default 127.0.0.1:8765, as foxglove_bridge) speaking
//! the Foxglove WebSocket protocol ([`crate::Hub`]). It reads the suite's
//! topics as raw CDR, as the recorder does (through the bus in a
//! container), advertises each as a channel (encoding `cdr`, schema
//! `ros2msg`: the text the bag carries) and forwards every message to the
//! clients subscribed to it, and the derived channels
//! ([`crate::derived`], JSON) beside them. The DDS side never waits for a
//! socket: each client has its own task writing its bounded queue out, so
//! a slow client loses frames (counted on /diagnostics:
//! `client_frames_dropped`) and a client that sends garbage is
//! disconnected (`rejected:client_garbage`).

use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::rc::Rc;
use std::time::Duration;

use ftc_params::ParamValue;
use ftc_rosnode::run::{stopped, NodeFuture};
use ftc_rosnode::setup::NodeSetup;
use ftc_rosnode::NodeHost;
use futures::stream::StreamExt;
use futures::SinkExt;
use recorder_node::node::{
    bus_stream, dds_type_of_ros, raw_items, raw_reader, suite_topic, suite_topics, RawStream,
};
use ros2_client::Context;
use serde_json::{json, Value};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{watch, Notify};
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::{HeaderValue, StatusCode};
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::protocol::CloseFrame;
use tokio_tungstenite::tungstenite::Message;

use crate::derived::{Derived, Input};
use crate::{choose_subprotocol, Frame, Hub, SUBPROTOCOLS};

/// The address `ftc launch --live` and the node use by default.
pub const DEFAULT_ADDRESS: &str = "127.0.0.1:8765";
/// Frames a client may have queued before new ones are dropped.
pub const DEFAULT_QUEUE: usize = 16384;
/// How often (ms) the clients' writers are woken while messages come in.
const FLUSH_MS: u64 = 20;

pub fn run(ctx: Context, setup: NodeSetup, stop: watch::Receiver<bool>) -> NodeFuture {
    Box::pin(run_live(ctx, setup, stop))
}

/// `live_address`, `live_queue`, `live_wait_clients`.
struct LiveOptions {
    address: String,
    queue: usize,
    /// READY only once this many clients read every channel, or read some
    /// and have settled (`Hub::waiting_clients_ready`; 0: at once).
    wait_clients: usize,
}

fn read_options(setup: &NodeSetup) -> Result<LiveOptions, String> {
    let address = match setup.params.get("live_address") {
        None => DEFAULT_ADDRESS.to_string(),
        Some(ParamValue::String(s)) if !s.is_empty() => s.clone(),
        Some(v) => return Err(format!("parameter 'live_address': {v} is not HOST:PORT")),
    };
    let count = |name: &str, default: usize, min: i64| match setup.params.get(name) {
        None => Ok(default),
        Some(ParamValue::Integer(i)) if *i >= min => Ok(*i as usize),
        Some(v) => Err(format!(
            "parameter '{name}': {v} is not an integer >= {min}"
        )),
    };
    Ok(LiveOptions {
        address,
        queue: count("live_queue", DEFAULT_QUEUE, 1)?,
        wait_clients: count("live_wait_clients", 0, 0)?,
    })
}

/// The graph's parameters (those given to this node) as `getParameters` answers them.
fn params_json(setup: &NodeSetup) -> Vec<(String, Value)> {
    setup
        .params
        .iter()
        .map(|(k, v)| {
            let v = match v {
                ParamValue::Bool(b) => json!(b),
                ParamValue::Integer(i) => json!(i),
                ParamValue::Double(d) => json!(d),
                ParamValue::String(s) => json!(s),
                ParamValue::BoolArray(a) => json!(a),
                ParamValue::IntegerArray(a) => json!(a),
                ParamValue::DoubleArray(a) => json!(a),
                ParamValue::StringArray(a) => json!(a),
            };
            (k.clone(), v)
        })
        .collect()
}

/// Where the suite's messages come from: readers of this node's own
/// (created as clients subscribe), or the recorder beside it in this
/// process (`live_source:=recorder`, [`recorder_node::tap`]).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Source {
    Own,
    Recorder,
}

fn read_source(setup: &NodeSetup) -> Result<Source, String> {
    match setup.params.get("live_source") {
        None => Ok(Source::Own),
        Some(ParamValue::String(s)) if s == "dds" => Ok(Source::Own),
        Some(ParamValue::String(s)) if s == "recorder" => Ok(Source::Recorder),
        Some(v) => Err(format!(
            "parameter 'live_source': {v} is neither 'dds' nor 'recorder'"
        )),
    }
}

/// The hub, each connected client's wake-up, and what the messages go through.
struct Shared {
    hub: RefCell<Hub>,
    wake: RefCell<HashMap<u64, Rc<Notify>>>,
    handshakes_refused: RefCell<u64>,
    derived: RefCell<Derived>,
    /// Suite topic or derived topic -> channel id.
    channel_of: HashMap<String, u32>,
    derived_ids: Vec<u32>,
    /// Frames were queued since the writers were last woken.
    queued: Cell<bool>,
    last_message: Cell<tokio::time::Instant>,
    undecodable: Cell<u64>,
    /// A client subscribed, unsubscribed or left: the readers are reconciled.
    changed: Notify,
}

impl Shared {
    fn wake_all(&self) {
        for n in self.wake.borrow().values() {
            n.notify_one();
        }
    }

    /// A suite message: to the clients subscribed to its channel, and
    /// into the derived channels if a client reads one of them.
    fn on_message(&self, topic: &str, bytes: &[u8], publish_ns: u64) {
        self.last_message.set(tokio::time::Instant::now());
        let ts = if publish_ns > 0 {
            publish_ns
        } else {
            ftc_rosnode::time::wall_ns()
        };
        let mut hub = self.hub.borrow_mut();
        if let Some(id) = self.channel_of.get(topic) {
            hub.publish(*id, ts, bytes);
        }
        if self.derived_ids.iter().any(|d| hub.is_subscribed(*d)) {
            for (t, v) in derive(&mut self.derived.borrow_mut(), topic, bytes) {
                if let Some(id) = self.channel_of.get(t) {
                    hub.publish(*id, ts, v.to_string().as_bytes());
                }
            }
        }
        self.queued.set(true);
    }
}

/// One suite topic this node may read itself.
struct TopicReader {
    name: String,
    ros_type: String,
    qos: recorder_node::QosProfileInfo,
    channel: u32,
    /// Feeds a derived channel.
    derived_input: bool,
    /// The task owning the reader (aborted: the reader is dropped).
    task: Option<tokio::task::JoinHandle<()>>,
}

/// This node's own readers, created for the topics a client reads and
/// dropped when none does (as foxglove_bridge).
struct Readers {
    list: Vec<TopicReader>,
    dp: rustdds::DomainParticipant,
    subscriber: rustdds::Subscriber,
    opened: u64,
    max: u64,
}

impl Readers {
    fn active(&self) -> u64 {
        self.list.iter().filter(|r| r.task.is_some()).count() as u64
    }

    /// A reader for every topic a client reads (every topic while
    /// `pinned`), none for the others.
    fn reconcile(&mut self, shared: &Rc<Shared>, pinned: bool) -> Result<(), String> {
        let (subs, derived_on) = {
            let hub = shared.hub.borrow();
            let subs = hub.subscribed_channels();
            let on = shared.derived_ids.iter().any(|d| subs.contains(d));
            (subs, on)
        };
        for r in &mut self.list {
            let want = pinned || subs.contains(&r.channel) || (derived_on && r.derived_input);
            match (&r.task, want) {
                (None, true) => {
                    let via_bus = if ftc_rosnode::bus::enabled_for(&r.name) {
                        bus_stream(&r.name, &r.ros_type)
                    } else {
                        None
                    };
                    let sh = shared.clone();
                    let task = match via_bus {
                        Some(st) => tokio::task::spawn_local(forward(st, sh)),
                        None => {
                            let reader = raw_reader(
                                &self.dp,
                                &self.subscriber,
                                &r.name,
                                &dds_type_of_ros(&r.ros_type),
                                r.qos,
                            )?;
                            let name = r.name.clone();
                            tokio::task::spawn_local(async move {
                                let items = raw_items(&reader, &name);
                                forward(items, sh).await;
                            })
                        }
                    };
                    r.task = Some(task);
                    self.opened += 1;
                }
                (Some(_), false) => {
                    if let Some(t) = r.task.take() {
                        t.abort();
                    }
                }
                _ => {}
            }
        }
        self.max = self.max.max(self.active());
        Ok(())
    }

    fn close(&mut self) {
        for r in &mut self.list {
            if let Some(t) = r.task.take() {
                t.abort();
            }
        }
    }
}

/// A reader's messages into the hub.
async fn forward(mut items: RawStream<'_>, shared: Rc<Shared>) {
    while let Some((topic, item)) = items.next().await {
        match item {
            Some((bytes, publish_ns)) => shared.on_message(&topic, &bytes, publish_ns),
            None => shared.undecodable.set(shared.undecodable.get() + 1),
        }
    }
}

/// Every channel, advertised from the topic table (no reader yet), then
/// the derived ones: the topic readers to open on demand, each channel's
/// id by topic, and the derived channels' ids.
fn advertise(hub: &mut Hub, agents: usize) -> (Vec<TopicReader>, HashMap<String, u32>, Vec<u32>) {
    let mut list = Vec::new();
    let mut channel_of: HashMap<String, u32> = HashMap::new();
    for name in suite_topics(agents) {
        let Some((ros_type, qos)) = suite_topic(&name) else {
            continue;
        };
        let schema = recorder_node::schema_of(&ros_type).unwrap_or_default();
        let id = hub.add_channel(&name, "cdr", &ros_type, &schema, "ros2msg");
        channel_of.insert(name.clone(), id);
        let last = name.rsplit_once('/').map_or("", |(_, l)| l);
        let derived_input = ftc_rosnode::setup::agent_from_namespace(
            name.rsplit_once('/').map_or("", |(ns, _)| ns),
        )
        .is_some()
            && [
                ftc_rosnode::topics::STATE,
                ftc_rosnode::topics::ESTIMATE,
                ftc_rosnode::topics::TRIGGER,
                ftc_rosnode::topics::PACKETS_IN,
                ftc_rosnode::topics::CONTROL_IN,
            ]
            .contains(&last);
        list.push(TopicReader {
            name,
            ros_type,
            qos,
            channel: id,
            derived_input,
            task: None,
        });
    }
    let mut derived_ids = Vec::new();
    for d in Derived::channels(agents) {
        let id = hub.add_channel(d.topic, "json", d.schema_name, &d.schema, "jsonschema");
        channel_of.insert(d.topic.to_string(), id);
        derived_ids.push(id);
    }
    (list, channel_of, derived_ids)
}

async fn run_live(
    ctx: Context,
    setup: NodeSetup,
    mut stop: watch::Receiver<bool>,
) -> Result<(), String> {
    let opts = read_options(&setup)?;
    let source = read_source(&setup)?;
    let listener = TcpListener::bind(&opts.address)
        .await
        .map_err(|e| format!("live view: cannot listen on {}: {e}", opts.address))?;
    let mut host = NodeHost::new(&ctx, &setup, &[], |_, _| Ok(()))?;
    let session = format!("{}", ftc_rosnode::time::wall_ns());
    let mut hub = Hub::new("ftc-mas /foxglove", &session, opts.queue);
    hub.set_params(params_json(&setup));
    let dims = setup.scenario.dims;
    let dp = ctx.domain_participant();
    let subscriber = dp
        .create_subscriber(&rustdds::QosPolicyBuilder::new().build())
        .map_err(|e| format!("cannot create a DDS subscriber: {e:?}"))?;
    let (list, channel_of, derived_ids) = advertise(&mut hub, dims.agents());
    let channels = channel_of.len();
    let shared = Rc::new(Shared {
        hub: RefCell::new(hub),
        wake: RefCell::new(HashMap::new()),
        handshakes_refused: RefCell::new(0),
        derived: RefCell::new(Derived::new(dims.agents())),
        channel_of,
        derived_ids,
        queued: Cell::new(false),
        last_message: Cell::new(tokio::time::Instant::now()),
        undecodable: Cell::new(0),
        changed: Notify::new(),
    });
    let mut readers = Readers {
        list,
        dp,
        subscriber,
        opened: 0,
        max: 0,
    };
    if source == Source::Recorder {
        // The recorder of this process reads every suite topic: its
        // messages come in through the tap, and this node reads nothing.
        let sh = shared.clone();
        recorder_node::tap::install(Rc::new(move |t, b, ts| sh.on_message(t, b, ts)));
    }
    // Step 0 waits for clients: their topics are read from the start,
    // so nothing published after READY can be missed.
    let pin = |announced: bool| source == Source::Own && opts.wait_clients > 0 && !announced;
    if pin(false) {
        readers.reconcile(&shared, true)?;
    }
    log_start(&mut host, &opts.address, channels, source);
    let mut diag = tokio::time::interval(setup.diagnostics_period());
    // `Hub::waiting_clients_ready` counts these checks (SETTLE_CHECKS).
    let mut check_ready = tokio::time::interval(Duration::from_millis(crate::READY_CHECK_MS));
    // The clients' writers are woken at most every FLUSH_MS, so each
    // writes what came meanwhile in one go (fewer syscalls on both sides).
    let mut flush = tokio::time::interval(Duration::from_millis(FLUSH_MS));
    flush.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut announced_ready = false;
    let mut stopping: Option<tokio::time::Instant> = None;
    let result = loop {
        tokio::select! {
            _ = flush.tick() => {
                if shared.queued.replace(false) {
                    shared.wake_all();
                }
            },
            _ = shared.changed.notified() => {
                if source == Source::Own {
                    if let Err(e) = readers.reconcile(&shared, pin(announced_ready)) {
                        break Err(e);
                    }
                }
            },
            accepted = listener.accept() => {
                if let Ok((tcp, _)) = accepted {
                    let _ = tcp.set_nodelay(true);
                    tokio::task::spawn_local(serve_client(tcp, shared.clone()));
                }
            },
            _ = check_ready.tick(), if !announced_ready => {
                if shared.hub.borrow_mut().waiting_clients_ready() >= opts.wait_clients {
                    announced_ready = true;
                    if source == Source::Own {
                        if let Err(e) = readers.reconcile(&shared, false) {
                            break Err(e);
                        }
                    }
                    host.ready();
                }
            },
            _ = diag.tick() => {
                publish_counts(&mut host, &shared, &readers);
                if announced_ready { host.tick() } else { host.publish_diagnostics() }
                if let Some(t) = stopping {
                    if tokio::time::Instant::now() >= t {
                        break Ok(());
                    }
                }
            },
            _ = tokio::time::sleep(Duration::from_millis(100)), if stopping.is_some() => {
                if stopping.is_some_and(|t| tokio::time::Instant::now() >= t)
                    || shared.last_message.get().elapsed() > Duration::from_millis(500)
                {
                    break Ok(());
                }
            },
            _ = stopped(&mut stop), if stopping.is_none() => {
                // Forward what is still arriving: until 0.5 s without a message, at most 3 s.
                stopping = Some(tokio::time::Instant::now() + Duration::from_secs(3));
            },
        }
    };
    if source == Source::Recorder {
        recorder_node::tap::clear();
    }
    readers.close();
    result?;
    finish(&mut host, &shared, &readers);
    Ok(())
}

fn log_start(host: &mut NodeHost, address: &str, channels: usize, source: Source) {
    host.log(
        log::Level::Info,
        &format!(
            "live view on ws://{address} ({channels} channels; subprotocols {}; messages from {})",
            SUBPROTOCOLS.join(", "),
            match source {
                Source::Own => "its own readers, of the channels clients read",
                Source::Recorder => "the recorder of this process",
            }
        ),
    );
}

/// What the last messages queued goes out before the node closes; the
/// last counts.
fn finish(host: &mut NodeHost, shared: &Shared, readers: &Readers) {
    shared.wake_all();
    publish_counts(host, shared, readers);
    host.publish_diagnostics();
    let c = shared.hub.borrow().counters();
    host.log(
        log::Level::Info,
        &format!(
            "live view closed: {} clients served, {} frames queued, {} dropped, {} topic readers opened",
            c.clients_total, c.frames_queued, c.frames_dropped, readers.opened
        ),
    );
}

/// The hub's counts as this node's /diagnostics keys.
fn publish_counts(host: &mut NodeHost, shared: &Shared, readers: &Readers) {
    let c = shared.hub.borrow().counters();
    let clients = shared.hub.borrow().clients() as u64;
    let max = clients.max(host.counters.get("clients_max"));
    for (key, v) in [
        ("messages_in", c.messages_in),
        ("clients_total", c.clients_total),
        ("client_frames_queued", c.frames_queued),
        ("client_frames_dropped", c.frames_dropped),
        ("clients_max", max),
        ("topic_readers_opened", readers.opened),
        ("topic_readers_max", readers.max),
    ] {
        let now = host.counters.get(key);
        host.counters.add(key, v.saturating_sub(now));
    }
    let refused = *shared.handshakes_refused.borrow();
    for (reason, total) in [
        ("client_garbage", c.clients_garbage),
        ("handshake", refused),
        ("undecodable", shared.undecodable.get()),
    ] {
        let seen = host.counters.get(&format!("rejected:{reason}"));
        for _ in seen..total {
            host.counters.reject(reason);
        }
    }
}

/// One client: the handshake (a Foxglove subprotocol or a 400), then its
/// queue written out while its requests are read, until it leaves or
/// sends garbage.
async fn serve_client(tcp: TcpStream, shared: Rc<Shared>) {
    let callback = |req: &Request, mut resp: Response| {
        let offered = req
            .headers()
            .get("sec-websocket-protocol")
            .and_then(|v| v.to_str().ok())
            .unwrap_or("");
        match choose_subprotocol(offered) {
            Some(p) => {
                resp.headers_mut()
                    .insert("sec-websocket-protocol", HeaderValue::from_static(p));
                Ok(resp)
            }
            None => {
                let mut e = ErrorResponse::new(Some(format!(
                    "offer one of the subprotocols {}",
                    SUBPROTOCOLS.join(", ")
                )));
                *e.status_mut() = StatusCode::BAD_REQUEST;
                Err(e)
            }
        }
    };
    let ws = match tokio::time::timeout(
        Duration::from_secs(10),
        tokio_tungstenite::accept_hdr_async(tcp, callback),
    )
    .await
    {
        Ok(Ok(ws)) => ws,
        _ => {
            *shared.handshakes_refused.borrow_mut() += 1;
            return;
        }
    };
    let (mut sink, mut source) = ws.split();
    let id = shared.hub.borrow_mut().connect();
    let notify = Rc::new(Notify::new());
    shared.wake.borrow_mut().insert(id, notify.clone());
    notify.notify_one();
    let writer = async {
        loop {
            notify.notified().await;
            let mut n = 0;
            loop {
                let f = shared.hub.borrow_mut().pop(id);
                let Some(f) = f else { break };
                let m = match f {
                    Frame::Text(t) => Message::text(t),
                    Frame::Binary(b) => Message::binary(b),
                };
                if sink.feed(m).await.is_err() {
                    return;
                }
                n += 1;
            }
            if n > 0 && sink.flush().await.is_err() {
                return;
            }
        }
    };
    let reader = async {
        while let Some(m) = source.next().await {
            let r = match m {
                Ok(Message::Text(t)) => shared.hub.borrow_mut().text(id, t.as_str()),
                Ok(Message::Binary(b)) => Err(shared.hub.borrow_mut().binary(id, &b)),
                Ok(Message::Close(_)) => return None,
                Ok(_) => Ok(()),
                // A frame that is not WebSocket (bad opcode, bad UTF-8, ...).
                Err(e) => {
                    shared.hub.borrow_mut().reject_client(id);
                    return Some(format!("a malformed WebSocket frame ({e})"));
                }
            };
            if let Err(e) = r {
                return Some(e.to_string());
            }
            // Its subscriptions may have changed: the readers follow them.
            shared.changed.notify_one();
            // What the request queued (parameterValues, a status) goes out now.
            notify.notify_one();
        }
        None
    };
    let garbage = tokio::select! {
        _ = writer => None,
        g = reader => g,
    };
    shared.hub.borrow_mut().disconnect(id);
    shared.wake.borrow_mut().remove(&id);
    shared.changed.notify_one();
    if let Some(why) = garbage {
        log::warn!("live view: a client sent {why}: disconnected");
        let bye = async {
            let _ = sink
                .send(Message::text(crate::status(
                    crate::ERROR,
                    &format!("disconnected: {why}"),
                )))
                .await;
            let _ = sink
                .send(Message::Close(Some(CloseFrame {
                    code: CloseCode::Protocol,
                    reason: "protocol violation".into(),
                })))
                .await;
        };
        let _ = tokio::time::timeout(Duration::from_secs(1), bye).await;
    }
}

/// A message as CDR with its encapsulation header, decoded as `T`.
fn cdr<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Option<T> {
    use rustdds::cdr_encoding::from_bytes;
    let body = bytes.get(4..)?;
    match bytes[1] {
        0x01 => from_bytes::<T, byteorder::LittleEndian>(body)
            .ok()
            .map(|v| v.0),
        0x00 => from_bytes::<T, byteorder::BigEndian>(body)
            .ok()
            .map(|v| v.0),
        _ => None,
    }
}

/// The derived messages a suite message completes (`/leader/state`,
/// `/follower_i/estimate`, `.../trigger`, `.../packets_in`, `.../control_in`).
fn derive(d: &mut Derived, topic: &str, bytes: &[u8]) -> Vec<(&'static str, Value)> {
    use ftc_msgs::ftc_msgs as m;
    use ftc_rosnode::topics;
    let Some((ns, last)) = topic.rsplit_once('/') else {
        return Vec::new();
    };
    let Some(agent) = ftc_rosnode::setup::agent_from_namespace(ns) else {
        return Vec::new();
    };
    let input = match last {
        topics::STATE => cdr::<m::AgentState>(bytes).map(|s| {
            d.input(Input::State {
                agent,
                step: s.step,
                x: &s.x,
                f_a: &s.f_a,
                f_s: &s.f_s,
            })
        }),
        topics::ESTIMATE => cdr::<m::Estimate>(bytes).map(|e| {
            d.input(Input::Estimate {
                agent,
                step: e.step,
                f_a_hat: &e.f_a_hat,
                f_s_hat: &e.f_s_hat,
            })
        }),
        topics::TRIGGER => cdr::<m::TriggerStatus>(bytes).map(|t| {
            d.input(Input::Trigger {
                agent,
                step: t.step,
                fired: t.fired,
                sigma: t.sigma,
            })
        }),
        topics::PACKETS_IN => cdr::<m::PacketDelivery>(bytes).map(|p| {
            d.input(Input::Delivery {
                receiver: agent,
                step: p.step,
                packets: p
                    .packets
                    .iter()
                    .map(|q| (q.agent as usize, q.stamp_step))
                    .collect(),
            })
        }),
        topics::CONTROL_IN => cdr::<m::ControlDelivery>(bytes).map(|c| {
            d.input(Input::Control {
                receiver: agent,
                step: c.step,
                generated: c.sequences.iter().map(|q| q.generation_step).collect(),
            })
        }),
        _ => None,
    };
    input.unwrap_or_default()
}
