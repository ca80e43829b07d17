//! The live view's core: the Foxglove WebSocket protocol (subprotocols
//! `foxglove.sdk.v1` and `foxglove.websocket.v1`) as a server speaks it,
//! without I/O. The channel table, the server's messages (serverInfo,
//! advertise, status, parameterValues, binary message data), the client's
//! requests parsed and checked, and [`Hub`]: every connected client's
//! subscriptions and its bounded queue of frames, so a slow client loses
//! frames (counted) instead of holding anything up. The node (`node.rs`,
//! feature `node`) only moves bytes between DDS, the hub and the sockets.

use std::collections::{BTreeMap, HashMap, VecDeque};

use serde_json::{json, Value};

#[cfg(feature = "node")]
pub mod node;

pub mod derived;

/// The subprotocols the server speaks, preferred first.
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.websocket.v1"];

/// The subprotocol to answer to a `Sec-WebSocket-Protocol` request header
/// (a comma-separated list): ours that the client offers, the newer
/// preferred; None if it offers neither.
pub fn choose_subprotocol(offered: &str) -> Option<&'static str> {
    let offered: Vec<&str> = offered.split(',').map(str::trim).collect();
    SUBPROTOCOLS.into_iter().find(|p| offered.contains(p))
}

/// One advertised channel: a topic with its encoding and schema.
#[derive(Debug, Clone, PartialEq)]
pub struct Channel {
    pub id: u32,
    pub topic: String,
    /// `cdr` (a ROS 2 message as it came over DDS) or `json`.
    pub encoding: &'static str,
    pub schema_name: String,
    pub schema: String,
    /// `ros2msg` (the `.msg` text with its dependencies, as in the bag) or `jsonschema`.
    pub schema_encoding: &'static str,
}

impl Channel {
    fn to_json(&self) -> Value {
        json!({
            "id": self.id,
            "topic": self.topic,
            "encoding": self.encoding,
            "schemaName": self.schema_name,
            "schema": self.schema,
            "schemaEncoding": self.schema_encoding,
        })
    }
}

/// The channel table: ids from 1 in the order topics are added, one per topic.
#[derive(Debug, Default)]
pub struct Channels {
    list: Vec<Channel>,
    by_topic: HashMap<String, u32>,
}

impl Channels {
    /// Adds `topic` (once: a second add returns the first id) and returns its id.
    pub fn add(
        &mut self,
        topic: &str,
        encoding: &'static str,
        schema_name: &str,
        schema: &str,
        schema_encoding: &'static str,
    ) -> u32 {
        if let Some(id) = self.by_topic.get(topic) {
            return *id;
        }
        let id = self.list.len() as u32 + 1;
        self.list.push(Channel {
            id,
            topic: topic.to_string(),
            encoding,
            schema_name: schema_name.to_string(),
            schema: schema.to_string(),
            schema_encoding,
        });
        self.by_topic.insert(topic.to_string(), id);
        id
    }

    pub fn id_of(&self, topic: &str) -> Option<u32> {
        self.by_topic.get(topic).copied()
    }

    pub fn get(&self, id: u32) -> Option<&Channel> {
        self.list.get((id as usize).checked_sub(1)?)
    }

    pub fn len(&self) -> usize {
        self.list.len()
    }

    pub fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    pub fn iter(&self) -> impl Iterator<Item = &Channel> {
        self.list.iter()
    }
}

/// What the server can do beyond channels: read the graph's parameters.
pub const CAPABILITIES: [&str; 1] = ["parameters"];

/// `serverInfo`, the first message to every client.
pub fn server_info(name: &str, session_id: &str) -> String {
    json!({
        "op": "serverInfo",
        "name": name,
        "capabilities": CAPABILITIES,
        "supportedEncodings": [],
        "metadata": {},
        "sessionId": session_id,
    })
    .to_string()
}

/// `advertise` of `channels`.
pub fn advertise<'a>(channels: impl Iterator<Item = &'a Channel>) -> String {
    let list: Vec<Value> = channels.map(Channel::to_json).collect();
    json!({"op": "advertise", "channels": list}).to_string()
}

/// Levels of `status`.
pub const INFO: u8 = 0;
pub const WARNING: u8 = 1;
pub const ERROR: u8 = 2;

/// `status`: something the client may show its user.
pub fn status(level: u8, message: &str) -> String {
    json!({"op": "status", "level": level, "message": message}).to_string()
}

/// `parameterValues` answering `getParameters` (request `id`, if it gave one).
pub fn parameter_values(params: &[(String, Value)], id: Option<&str>) -> String {
    let list: Vec<Value> = params
        .iter()
        .map(|(n, v)| json!({"name": n, "value": v}))
        .collect();
    let mut m = json!({"op": "parameterValues", "parameters": list});
    if let Some(id) = id {
        m["id"] = json!(id);
    }
    m.to_string()
}

/// Binary opcode of a message data frame (server to client).
pub const MESSAGE_DATA: u8 = 0x01;

/// A message data frame: opcode, subscription id (u32 LE), timestamp (ns,
/// u64 LE), the message as the channel encodes it.
pub fn message_data(subscription: u32, timestamp_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut v = Vec::with_capacity(13 + payload.len());
    v.push(MESSAGE_DATA);
    v.extend_from_slice(&subscription.to_le_bytes());
    v.extend_from_slice(&timestamp_ns.to_le_bytes());
    v.extend_from_slice(payload);
    v
}

/// A client's request, parsed and checked.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    /// (subscription id, channel id) pairs.
    Subscribe(Vec<(u32, u32)>),
    Unsubscribe(Vec<u32>),
    /// Names (empty: all), request id.
    GetParameters(Vec<String>, Option<String>),
    /// A well-formed request of a capability the server does not offer
    /// (its op): answered with a status, the connection stays.
    Unsupported(String),
}

/// What makes a client's frame garbage: the client is disconnected.
#[derive(Debug, Clone, PartialEq)]
pub enum ProtocolError {
    NotJson(String),
    NotAnObject,
    NoOp,
    /// A known op whose field is missing or of the wrong type.
    BadField(&'static str, &'static str),
    /// A binary frame (the server offers neither clientPublish nor services).
    Binary(usize),
}

impl std::fmt::Display for ProtocolError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ProtocolError::NotJson(e) => write!(f, "a text frame that is not JSON ({e})"),
            ProtocolError::NotAnObject => write!(f, "a JSON message that is not an object"),
            ProtocolError::NoOp => write!(f, "a JSON message without a string 'op'"),
            ProtocolError::BadField(op, field) => {
                write!(f, "'{op}' with a missing or malformed '{field}'")
            }
            ProtocolError::Binary(n) => write!(
                f,
                "a binary frame of {n} bytes (this server takes no client messages or service calls)"
            ),
        }
    }
}

fn u32_of(v: &Value) -> Option<u32> {
    v.as_u64().and_then(|x| u32::try_from(x).ok())
}

fn array_of<'a>(
    m: &'a Value,
    op: &'static str,
    field: &'static str,
) -> Result<&'a Vec<Value>, ProtocolError> {
    m.get(field)
        .and_then(Value::as_array)
        .ok_or(ProtocolError::BadField(op, field))
}

/// Parses a client's text frame.
pub fn parse_request(text: &str) -> Result<Request, ProtocolError> {
    let m: Value = serde_json::from_str(text).map_err(|e| ProtocolError::NotJson(e.to_string()))?;
    if !m.is_object() {
        return Err(ProtocolError::NotAnObject);
    }
    let op = m
        .get("op")
        .and_then(Value::as_str)
        .ok_or(ProtocolError::NoOp)?;
    match op {
        "subscribe" => {
            let bad = ProtocolError::BadField("subscribe", "subscriptions");
            array_of(&m, "subscribe", "subscriptions")?
                .iter()
                .map(|s| {
                    match (
                        s.get("id").and_then(u32_of),
                        s.get("channelId").and_then(u32_of),
                    ) {
                        (Some(id), Some(ch)) => Ok((id, ch)),
                        _ => Err(bad.clone()),
                    }
                })
                .collect::<Result<_, _>>()
                .map(Request::Subscribe)
        }
        "unsubscribe" => array_of(&m, "unsubscribe", "subscriptionIds")?
            .iter()
            .map(|s| u32_of(s).ok_or(ProtocolError::BadField("unsubscribe", "subscriptionIds")))
            .collect::<Result<_, _>>()
            .map(Request::Unsubscribe),
        "getParameters" => {
            let names = array_of(&m, "getParameters", "parameterNames")?
                .iter()
                .map(|n| {
                    n.as_str()
                        .map(str::to_string)
                        .ok_or(ProtocolError::BadField("getParameters", "parameterNames"))
                })
                .collect::<Result<_, _>>()?;
            let id = match m.get("id") {
                None | Some(Value::Null) => None,
                Some(Value::String(s)) => Some(s.clone()),
                Some(_) => return Err(ProtocolError::BadField("getParameters", "id")),
            };
            Ok(Request::GetParameters(names, id))
        }
        other => Ok(Request::Unsupported(other.to_string())),
    }
}

/// A frame for a client's socket.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    Text(String),
    Binary(Vec<u8>),
}

/// The period at which the node calls [`Hub::waiting_clients_ready`].
pub const READY_CHECK_MS: u64 = 20;

/// How long a client that reads only some channels must leave its
/// subscriptions unchanged to count as ready.
pub const SETTLE_MS: u64 = 500;

/// [`SETTLE_MS`] in readiness checks ([`Hub::waiting_clients_ready`]
/// counts calls, one every [`READY_CHECK_MS`]).
pub const SETTLE_CHECKS: u32 = (SETTLE_MS / READY_CHECK_MS) as u32;
const _: () = assert!(SETTLE_CHECKS > 0 && SETTLE_MS.is_multiple_of(READY_CHECK_MS));

/// One client: its subscriptions and its bounded queue.
#[derive(Debug)]
pub struct Client {
    /// subscription id -> channel id, and back.
    subs: BTreeMap<u32, u32>,
    by_channel: HashMap<u32, u32>,
    queue: VecDeque<Frame>,
    capacity: usize,
    /// Frames dropped because the queue was full.
    pub dropped: u64,
    /// Consecutive [`Hub::waiting_clients_ready`] checks over which its
    /// subscriptions did not change.
    quiet_checks: u32,
}

impl Client {
    pub fn new(capacity: usize) -> Client {
        Client {
            subs: BTreeMap::new(),
            by_channel: HashMap::new(),
            queue: VecDeque::with_capacity(capacity.min(4096)),
            capacity: capacity.max(1),
            dropped: 0,
            quiet_checks: 0,
        }
    }

    /// Queues `f`, or drops it (counted) when the queue is full.
    pub fn push(&mut self, f: Frame) -> bool {
        if self.queue.len() >= self.capacity {
            self.dropped += 1;
            return false;
        }
        self.queue.push_back(f);
        true
    }

    pub fn pop(&mut self) -> Option<Frame> {
        self.queue.pop_front()
    }

    pub fn queued(&self) -> usize {
        self.queue.len()
    }

    /// The subscription of `channel`, if any.
    pub fn subscription(&self, channel: u32) -> Option<u32> {
        self.by_channel.get(&channel).copied()
    }

    /// Whether the client reads every channel of `channels` (and there is one).
    pub fn subscribed_to_all(&self, channels: &Channels) -> bool {
        !channels.is_empty() && channels.iter().all(|c| self.by_channel.contains_key(&c.id))
    }

    /// Handles a parsed request; what is refused is answered with a status.
    fn handle(&mut self, r: Request, channels: &Channels, params: &[(String, Value)]) {
        if matches!(r, Request::Subscribe(_) | Request::Unsubscribe(_)) {
            self.quiet_checks = 0;
        }
        match r {
            Request::Subscribe(list) => {
                for (id, ch) in list {
                    if channels.get(ch).is_none() {
                        self.push(Frame::Text(status(
                            WARNING,
                            &format!("subscribe: no channel {ch}"),
                        )));
                    } else if self.subs.contains_key(&id) || self.by_channel.contains_key(&ch) {
                        self.push(Frame::Text(status(
                            WARNING,
                            &format!("subscribe: subscription {id} or channel {ch} already in use"),
                        )));
                    } else {
                        self.subs.insert(id, ch);
                        self.by_channel.insert(ch, id);
                    }
                }
            }
            Request::Unsubscribe(ids) => {
                for id in ids {
                    if let Some(ch) = self.subs.remove(&id) {
                        self.by_channel.remove(&ch);
                    }
                }
            }
            Request::GetParameters(names, id) => {
                let chosen: Vec<(String, Value)> = params
                    .iter()
                    .filter(|(n, _)| names.is_empty() || names.contains(n))
                    .cloned()
                    .collect();
                self.push(Frame::Text(parameter_values(&chosen, id.as_deref())));
            }
            Request::Unsupported(op) => {
                self.push(Frame::Text(status(
                    WARNING,
                    &format!("'{op}' is not supported by this server (capabilities: parameters)"),
                )));
            }
        }
    }
}

/// Counts of the hub, published on /diagnostics by the node.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct HubCounters {
    pub clients_total: u64,
    /// Clients disconnected for sending garbage.
    pub clients_garbage: u64,
    pub messages_in: u64,
    /// Message data frames queued for a client.
    pub frames_queued: u64,
    /// Frames lost to full client queues.
    pub frames_dropped: u64,
}

/// Every client, the channel table, the graph's parameters.
#[derive(Debug)]
pub struct Hub {
    pub channels: Channels,
    clients: BTreeMap<u64, Client>,
    next_client: u64,
    capacity: usize,
    name: String,
    session_id: String,
    params: Vec<(String, Value)>,
    counters: HubCounters,
    /// Frames dropped by clients that have left.
    dropped_gone: u64,
}

impl Hub {
    /// A hub whose clients queue at most `capacity` frames each.
    pub fn new(name: &str, session_id: &str, capacity: usize) -> Hub {
        Hub {
            channels: Channels::default(),
            clients: BTreeMap::new(),
            next_client: 1,
            capacity,
            name: name.to_string(),
            session_id: session_id.to_string(),
            params: Vec::new(),
            counters: HubCounters::default(),
            dropped_gone: 0,
        }
    }

    /// The parameters `getParameters` answers with.
    pub fn set_params(&mut self, params: Vec<(String, Value)>) {
        self.params = params;
    }

    /// Adds a channel and advertises it to the connected clients.
    pub fn add_channel(
        &mut self,
        topic: &str,
        encoding: &'static str,
        schema_name: &str,
        schema: &str,
        schema_encoding: &'static str,
    ) -> u32 {
        let before = self.channels.len();
        let id = self
            .channels
            .add(topic, encoding, schema_name, schema, schema_encoding);
        if self.channels.len() > before {
            let text = advertise(self.channels.get(id).into_iter());
            for c in self.clients.values_mut() {
                c.push(Frame::Text(text.clone()));
            }
        }
        id
    }

    /// A new client: serverInfo and every channel advertised are queued for it.
    pub fn connect(&mut self) -> u64 {
        let id = self.next_client;
        self.next_client += 1;
        let mut c = Client::new(self.capacity);
        c.push(Frame::Text(server_info(&self.name, &self.session_id)));
        if !self.channels.is_empty() {
            c.push(Frame::Text(advertise(self.channels.iter())));
        }
        self.clients.insert(id, c);
        self.counters.clients_total += 1;
        id
    }

    pub fn disconnect(&mut self, id: u64) {
        if let Some(c) = self.clients.remove(&id) {
            self.dropped_gone += c.dropped;
        }
    }

    /// A text frame from client `id`; garbage disconnects it (the error
    /// says why, to be sent as its last status).
    pub fn text(&mut self, id: u64, text: &str) -> Result<(), ProtocolError> {
        let r = parse_request(text);
        let Some(c) = self.clients.get_mut(&id) else {
            return Ok(());
        };
        match r {
            Ok(r) => {
                c.handle(r, &self.channels, &self.params);
                Ok(())
            }
            Err(e) => {
                self.reject_client(id);
                Err(e)
            }
        }
    }

    /// A binary frame from client `id`: garbage (see [`ProtocolError::Binary`]).
    pub fn binary(&mut self, id: u64, data: &[u8]) -> ProtocolError {
        self.reject_client(id);
        ProtocolError::Binary(data.len())
    }

    /// Disconnects client `id` for sending garbage (counted once).
    pub fn reject_client(&mut self, id: u64) {
        if self.clients.contains_key(&id) {
            self.counters.clients_garbage += 1;
            self.disconnect(id);
        }
    }

    /// A message on `channel`: a message data frame for each subscribed client.
    pub fn publish(&mut self, channel: u32, timestamp_ns: u64, payload: &[u8]) {
        self.counters.messages_in += 1;
        for c in self.clients.values_mut() {
            if let Some(sub) = c.subscription(channel) {
                if c.push(Frame::Binary(message_data(sub, timestamp_ns, payload))) {
                    self.counters.frames_queued += 1;
                }
            }
        }
    }

    /// The next frame for client `id` (None: nothing queued, or gone).
    pub fn pop(&mut self, id: u64) -> Option<Frame> {
        self.clients.get_mut(&id)?.pop()
    }

    pub fn is_connected(&self, id: u64) -> bool {
        self.clients.contains_key(&id)
    }

    pub fn client_ids(&self) -> Vec<u64> {
        self.clients.keys().copied().collect()
    }

    pub fn clients(&self) -> usize {
        self.clients.len()
    }

    /// Whether a client reads `channel`.
    pub fn is_subscribed(&self, channel: u32) -> bool {
        self.clients
            .values()
            .any(|c| c.subscription(channel).is_some())
    }

    /// The channels some client reads (what the node needs readers for).
    pub fn subscribed_channels(&self) -> std::collections::BTreeSet<u32> {
        self.clients
            .values()
            .flat_map(|c| c.by_channel.keys().copied())
            .collect()
    }

    /// Clients that read every channel.
    pub fn fully_subscribed(&self) -> usize {
        self.clients
            .values()
            .filter(|c| c.subscribed_to_all(&self.channels))
            .count()
    }

    /// The clients step 0 may start for (`live_wait_clients`), called at a
    /// fixed period (the node: every [`READY_CHECK_MS`]): those that read every
    /// channel, and those that read some channels and have not changed
    /// their subscriptions over the last [`SETTLE_CHECKS`] calls, as a
    /// Foxglove with a layout open reads only the layout's topics. Each
    /// call counts one check for every client.
    pub fn waiting_clients_ready(&mut self) -> usize {
        let channels = &self.channels;
        let mut ready = 0;
        for c in self.clients.values_mut() {
            c.quiet_checks = c.quiet_checks.saturating_add(1);
            if c.subscribed_to_all(channels)
                || (!c.subs.is_empty() && c.quiet_checks > SETTLE_CHECKS)
            {
                ready += 1;
            }
        }
        ready
    }

    pub fn counters(&self) -> HubCounters {
        let mut c = self.counters;
        c.frames_dropped =
            self.dropped_gone + self.clients.values().map(|c| c.dropped).sum::<u64>();
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hub() -> Hub {
        let mut h = Hub::new("ftc", "s1", 4);
        h.add_channel("/a", "cdr", "pkg/msg/A", "float64 x\n", "ros2msg");
        h.add_channel("/b", "cdr", "pkg/msg/B", "int32 y\n", "ros2msg");
        h
    }

    /// Client `id` subscribes to `channel` as subscription `sub`.
    fn subscribe(h: &mut Hub, id: u64, sub: u32, channel: u32) {
        let text = format!(
            r#"{{"op":"subscribe","subscriptions":[{{"id":{sub},"channelId":{channel}}}]}}"#
        );
        h.text(id, &text).unwrap();
    }

    fn texts(h: &mut Hub, id: u64) -> Vec<Value> {
        let mut out = Vec::new();
        while let Some(f) = h.pop(id) {
            if let Frame::Text(t) = f {
                out.push(serde_json::from_str(&t).unwrap());
            }
        }
        out
    }

    #[test]
    fn subprotocol_prefers_the_sdk_and_refuses_others() {
        assert_eq!(
            choose_subprotocol("foxglove.websocket.v1, foxglove.sdk.v1"),
            Some("foxglove.sdk.v1")
        );
        assert_eq!(
            choose_subprotocol("foxglove.websocket.v1"),
            Some("foxglove.websocket.v1")
        );
        assert_eq!(choose_subprotocol("chat, superchat"), None);
        assert_eq!(choose_subprotocol(""), None);
    }

    #[test]
    fn a_client_gets_server_info_then_every_channel_and_later_ones() {
        let mut h = hub();
        let id = h.connect();
        let m = texts(&mut h, id);
        assert_eq!(m[0]["op"], "serverInfo");
        assert_eq!(m[0]["capabilities"], json!(["parameters"]));
        assert_eq!(m[1]["op"], "advertise");
        let chans = m[1]["channels"].as_array().unwrap();
        assert_eq!(chans.len(), 2);
        assert_eq!(chans[0]["topic"], "/a");
        assert_eq!(chans[0]["encoding"], "cdr");
        assert_eq!(chans[0]["schemaEncoding"], "ros2msg");
        assert_eq!(chans[1]["schema"], "int32 y\n");
        // A channel added later is advertised to connected clients; a topic is one channel.
        assert_eq!(h.add_channel("/c", "json", "C", "{}", "jsonschema"), 3);
        assert_eq!(h.add_channel("/a", "cdr", "pkg/msg/A", "", "ros2msg"), 1);
        let m = texts(&mut h, id);
        assert_eq!(m.len(), 1);
        assert_eq!(m[0]["channels"][0]["id"], 3);
    }

    #[test]
    fn message_data_frames_carry_the_subscription_and_timestamp() {
        let mut h = hub();
        let id = h.connect();
        texts(&mut h, id);
        h.publish(1, 5, b"x"); // not subscribed yet: nothing
        assert_eq!(h.pop(id), None);
        subscribe(&mut h, id, 7, 2);
        h.publish(1, 5, b"x");
        h.publish(2, 0x0102, &[9, 8]);
        let Some(Frame::Binary(b)) = h.pop(id) else {
            panic!("no frame")
        };
        assert_eq!(b, vec![1, 7, 0, 0, 0, 2, 1, 0, 0, 0, 0, 0, 0, 9, 8]);
        assert_eq!(h.pop(id), None);
        h.text(id, r#"{"op":"unsubscribe","subscriptionIds":[7]}"#)
            .unwrap();
        h.publish(2, 0, b"z");
        assert_eq!(h.pop(id), None);
        assert_eq!(h.counters().messages_in, 4);
        assert_eq!(h.counters().frames_queued, 1);
    }

    #[test]
    fn a_full_queue_drops_and_counts_without_touching_other_clients() {
        let mut h = hub();
        let slow = h.connect();
        let fast = h.connect();
        for id in [slow, fast] {
            texts(&mut h, id);
            subscribe(&mut h, id, 0, 1);
        }
        for i in 0..10u64 {
            h.publish(1, i, b"m");
            while h.pop(fast).is_some() {}
        }
        // capacity 4: the slow client keeps the first 4 and drops 6.
        let mut kept = 0;
        while let Some(Frame::Binary(b)) = h.pop(slow) {
            assert_eq!(b[5], kept);
            kept += 1;
        }
        assert_eq!(kept, 4);
        assert_eq!(h.counters().frames_dropped, 6);
        assert_eq!(h.counters().frames_queued, 14);
        h.disconnect(slow);
        assert_eq!(
            h.counters().frames_dropped,
            6,
            "drops of a gone client stay counted"
        );
    }

    #[test]
    fn garbage_disconnects_only_its_client() {
        let bad = [
            "not json",
            "[1,2]",
            r#"{"no":"op"}"#,
            r#"{"op":"subscribe"}"#,
            r#"{"op":"subscribe","subscriptions":[{"id":-1,"channelId":1}]}"#,
            r#"{"op":"subscribe","subscriptions":[{"id":1,"channelId":"x"}]}"#,
            r#"{"op":"unsubscribe","subscriptionIds":["a"]}"#,
            r#"{"op":"getParameters","parameterNames":[1]}"#,
            r#"{"op":"getParameters","parameterNames":[],"id":5}"#,
        ];
        for (n, text) in bad.iter().enumerate() {
            let mut h = hub();
            let good = h.connect();
            let id = h.connect();
            assert!(h.text(id, text).is_err(), "{text}");
            assert!(!h.is_connected(id), "{text}");
            assert!(h.is_connected(good));
            assert_eq!(h.counters().clients_garbage, 1, "case {n}");
        }
        let mut h = hub();
        let id = h.connect();
        assert_eq!(h.binary(id, &[1, 2, 3]), ProtocolError::Binary(3));
        assert!(!h.is_connected(id));
    }

    #[test]
    fn refused_but_well_formed_requests_get_a_status_and_keep_the_client() {
        let mut h = hub();
        let id = h.connect();
        texts(&mut h, id);
        for text in [
            r#"{"op":"subscribe","subscriptions":[{"id":1,"channelId":99}]}"#,
            r#"{"op":"subscribe","subscriptions":[{"id":1,"channelId":1},{"id":1,"channelId":2}]}"#,
            r#"{"op":"setParameters","parameters":[]}"#,
        ] {
            h.text(id, text).unwrap();
            let m = texts(&mut h, id);
            assert_eq!(m.len(), 1, "{text}");
            assert_eq!(m[0]["op"], "status");
            assert_eq!(m[0]["level"], WARNING);
        }
        assert!(h.is_connected(id));
        assert_eq!(h.counters().clients_garbage, 0);
    }

    #[test]
    fn ready_counts_clients_reading_every_channel() {
        let mut h = hub();
        let a = h.connect();
        let _b = h.connect();
        assert_eq!(h.fully_subscribed(), 0);
        subscribe(&mut h, a, 0, 1);
        assert_eq!(h.fully_subscribed(), 0);
        subscribe(&mut h, a, 1, 2);
        assert_eq!(h.fully_subscribed(), 1);
        h.add_channel("/c", "json", "C", "{}", "jsonschema");
        assert_eq!(h.fully_subscribed(), 0);
    }

    #[test]
    fn a_client_reading_some_channels_is_ready_once_its_subscriptions_settle() {
        let mut h = hub();
        let all = h.connect();
        let some = h.connect();
        let none = h.connect();
        subscribe(&mut h, all, 0, 1);
        subscribe(&mut h, all, 1, 2);
        subscribe(&mut h, some, 0, 2);
        // The one reading every channel at once, the other not yet.
        assert_eq!(h.waiting_clients_ready(), 1);
        for _ in 1..SETTLE_CHECKS {
            assert_eq!(h.waiting_clients_ready(), 1);
        }
        // A change of subscriptions starts its wait again.
        subscribe(&mut h, some, 1, 1);
        let text = r#"{"op":"unsubscribe","subscriptionIds":[1]}"#;
        h.text(some, text).unwrap();
        for _ in 0..SETTLE_CHECKS {
            assert_eq!(h.waiting_clients_ready(), 1);
        }
        // Settled: counted; a client reading nothing never is.
        assert_eq!(h.waiting_clients_ready(), 2);
        assert_eq!(h.waiting_clients_ready(), 2);
        h.disconnect(all);
        assert_eq!(h.waiting_clients_ready(), 1);
        assert!(h.is_connected(none));
    }

    #[test]
    fn the_subscribed_channels_follow_subscribes_unsubscribes_and_departures() {
        let mut h = hub();
        assert!(h.subscribed_channels().is_empty());
        let a = h.connect();
        let b = h.connect();
        assert!(
            h.subscribed_channels().is_empty(),
            "connected, nothing read"
        );
        subscribe(&mut h, a, 0, 1);
        subscribe(&mut h, b, 5, 1);
        subscribe(&mut h, b, 6, 2);
        assert_eq!(h.subscribed_channels(), [1, 2].into());
        assert!(h.is_subscribed(2));
        h.text(b, r#"{"op":"unsubscribe","subscriptionIds":[6]}"#)
            .unwrap();
        assert_eq!(h.subscribed_channels(), [1].into());
        assert!(!h.is_subscribed(2));
        h.disconnect(a);
        assert_eq!(h.subscribed_channels(), [1].into(), "b still reads 1");
        h.disconnect(b);
        assert!(h.subscribed_channels().is_empty());
        assert!(!h.is_subscribed(1));
    }

    #[test]
    fn get_parameters_answers_all_or_the_named_with_the_request_id() {
        let mut h = hub();
        h.set_params(vec![("/x".into(), json!(1)), ("/y".into(), json!("s"))]);
        let id = h.connect();
        texts(&mut h, id);
        h.text(
            id,
            r#"{"op":"getParameters","parameterNames":[],"id":"r1"}"#,
        )
        .unwrap();
        h.text(id, r#"{"op":"getParameters","parameterNames":["/y"]}"#)
            .unwrap();
        let m = texts(&mut h, id);
        assert_eq!(m[0]["id"], "r1");
        assert_eq!(m[0]["parameters"].as_array().unwrap().len(), 2);
        assert_eq!(m[1]["parameters"], json!([{"name": "/y", "value": "s"}]));
        assert!(m[1].get("id").is_none());
    }
}
