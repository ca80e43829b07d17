//! Intra-process transport for the container (`ftc launch --container`):
//! nodes in one process hand each other their messages through in-memory
//! channels, as rclcpp's intra-process communication does, instead of
//! through the DDS stack. Every message is still published on DDS whenever
//! something outside the process subscribes (`ros2 topic echo`, rclpy,
//! another recorder), so the graph looks the same from outside. Inputs
//! from outside the process (fault commands, an external /clock) still come
//! over DDS; a node replaced by one outside the process (`--external`) is
//! not supported in a container.
//!
//! Off unless [`enable`] is called (by the container, before it starts the
//! nodes), or [`enable_only`] (a process that hosts some nodes of the
//! graph, `ftc host`: `ftc launch --group agent`): then the bus carries only
//! the topics whose every publisher is in the process (an agent's `output`
//! to its observer, ...), and every message on them also goes out on DDS;
//! every other topic is DDS only.

use std::any::{Any, TypeId};
use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock, Weak};
use std::task::Poll;

use ftc_msgs::RosMsg;
use futures::stream::{Stream, StreamExt};
use futures::task::AtomicWaker;
use ros2_client::{Node, Publisher, Subscription};

use crate::diag::Counters;
use crate::topics::QosClass;

/// Who wrote a message: a DDS writer (its GUID) or a publisher on the bus
/// (its number in the process).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Origin {
    Dds(u128),
    Bus(u64),
}

/// The bus's publishers are numbered in the process, for [`Origin::Bus`].
static NEXT_PUB: AtomicU64 = AtomicU64::new(0);

/// One subscriber's queue of messages and their publishers: a queue with
/// room for [`INBOX_ROOM`] from the start, so that no subscriber allocates
/// while the run goes unless it falls behind (tokio's unbounded channel
/// took a new block of 32 at its 33rd message: every channel of a container
/// at the same step).
struct Inbox<M> {
    queue: Mutex<VecDeque<(M, u64)>>,
    waker: AtomicWaker,
}

/// Room in a subscriber's queue from the start.
const INBOX_ROOM: usize = 16;

impl<M> Inbox<M> {
    fn new() -> Arc<Inbox<M>> {
        Arc::new(Inbox {
            queue: Mutex::new(VecDeque::with_capacity(INBOX_ROOM)),
            waker: AtomicWaker::new(),
        })
    }

    fn push(&self, m: (M, u64)) {
        self.queue.lock().expect("inbox lock").push_back(m);
        self.waker.wake();
    }

    fn pop(&self) -> Option<(M, u64)> {
        self.queue.lock().expect("inbox lock").pop_front()
    }
}

/// The receiving end of an [`Inbox`]; dropped, its publishers forget it.
pub(crate) struct Receiver<M> {
    inbox: Arc<Inbox<M>>,
}

impl<M> Receiver<M> {
    /// The next message (never None: the bus's publishers live as long as
    /// the process). Takes from tokio's budget as tokio's channels do, so
    /// that a node whose queue never empties still lets the others run.
    async fn recv(&mut self) -> Option<(M, u64)> {
        std::future::poll_fn(|cx| {
            let coop = std::task::ready!(tokio::task::coop::poll_proceed(cx));
            let m = match self.inbox.pop() {
                Some(m) => Some(m),
                None => {
                    self.inbox.waker.register(cx.waker());
                    self.inbox.pop()
                }
            };
            match m {
                Some(m) => {
                    coop.made_progress();
                    Poll::Ready(Some(m))
                }
                None => Poll::Pending,
            }
        })
        .await
    }
}

struct Channel<M> {
    subs: Vec<Weak<Inbox<M>>>,
    /// The last `depth` messages and their publishers, for late
    /// subscribers (transient local).
    history: VecDeque<(M, u64)>,
    depth: usize,
}

impl<M> Channel<M> {
    fn new(depth: usize) -> Channel<M> {
        Channel {
            subs: Vec::new(),
            // All of it now: grown as it fills, every channel of a
            // container would move its history at the same step (the
            // 32nd, the 64th; the deliveries' the 512th), tens of MB
            // copied and faulted in at once in a graph of hundreds.
            history: VecDeque::with_capacity(depth),
            depth,
        }
    }

    /// Keeps `m` in the history (the oldest goes when it is full).
    fn keep(&mut self, m: (M, u64)) {
        if self.depth == 0 {
            return;
        }
        if self.history.len() == self.depth {
            self.history.pop_front();
        }
        self.history.push_back(m);
    }

    /// The oldest message of a full history, taken out to make room.
    fn evict(&mut self) -> Option<(M, u64)> {
        if self.depth > 0 && self.history.len() == self.depth {
            self.history.pop_front()
        } else {
            None
        }
    }
}

#[derive(Default)]
struct Bus {
    topics: Mutex<HashMap<(String, TypeId), Arc<dyn Any + Send + Sync>>>,
    /// Publish on DDS even without a reader outside the participant (a
    /// recorder in the same process reads DDS).
    dds_always: bool,
    /// Only these topics (full names) go through the bus; None: all.
    only: Option<std::collections::BTreeSet<String>>,
}

static BUS: OnceLock<Bus> = OnceLock::new();

/// Turns the intra-process transport on for this process. With
/// `dds_always`, every message also goes out on DDS (for a DDS reader in
/// the same participant, which the participant does not count as remote).
pub fn enable(dds_always: bool) {
    let _ = BUS.set(Bus {
        dds_always,
        ..Bus::default()
    });
}

/// Turns the intra-process transport on for `topics` only (full names:
/// topics every publisher of which is in this process). Their messages
/// also go out on DDS, always: the readers of the rest of the graph are in
/// other processes.
pub fn enable_only(topics: impl IntoIterator<Item = String>) {
    let _ = BUS.set(Bus {
        dds_always: true,
        only: Some(topics.into_iter().collect()),
        ..Bus::default()
    });
}

/// The container's DDS participant, for [`has_remote_reader`]. Without
/// it the bus asks each publisher's node (ros2-client), whose count misses
/// readers when several nodes share one participant: each match event
/// reaches only one of the nodes' spinners.
static PARTICIPANT: OnceLock<ros2_client::dds::rustdds::DomainParticipant> = OnceLock::new();

/// Topics with a reader in another participant, as of [`REMOTE_AT_NS`].
struct RemoteReaders {
    topics: std::collections::BTreeSet<String>,
}

static REMOTE: Mutex<RemoteReaders> = Mutex::new(RemoteReaders {
    topics: std::collections::BTreeSet::new(),
});

/// Gives the bus the participant every node of the container shares, and
/// starts the thread that reads its discovery database for
/// [`has_remote_reader`] every [`REMOTE_REFRESH`].
pub fn set_participant(dp: ros2_client::dds::rustdds::DomainParticipant) {
    if PARTICIPANT.set(dp).is_ok() {
        let started = std::thread::Builder::new()
            .name("ftc-bus-readers".into())
            .spawn(|| loop {
                std::thread::sleep(REMOTE_REFRESH);
                refresh_remote();
            });
        if let Err(e) = started {
            // Then the publishes read it themselves, when it is due.
            log::warn!("cannot start the bus's discovery thread: {e}");
        } else {
            REFRESHER.store(true, Ordering::Release);
        }
    }
}

/// The DDS topic name of ROS topic `topic` (`/a/b` -> `rt/a/b`).
fn dds_topic(topic: &str) -> String {
    format!("rt/{}", topic.trim_start_matches('/'))
}

/// How often the discovery database is read again for
/// [`has_remote_reader`].
const REMOTE_REFRESH: std::time::Duration = std::time::Duration::from_millis(200);

/// When [`REMOTE`] was last read from the database (ns since [`EPOCH`];
/// `u64::MAX`: never). Two reads are more than [`REMOTE_REFRESH`] apart,
/// so the time also names the set: [`RemoteCache`]'s tag, so that a
/// publish in between needs neither the lock nor a lookup by name.
static REMOTE_AT_NS: AtomicU64 = AtomicU64::new(u64::MAX);
static EPOCH: OnceLock<std::time::Instant> = OnceLock::new();
/// Whether the thread of [`set_participant`] reads the database: then a
/// publish reads it only if nobody has yet (at a graph of hundreds of
/// nodes a read takes milliseconds, which a node's step must not wait
/// for; the set is as fresh as before, at most one refresh old).
static REFRESHER: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

fn now_ns() -> u64 {
    EPOCH
        .get_or_init(std::time::Instant::now)
        .elapsed()
        .as_nanos() as u64
}

/// Reads the topics of the readers outside this participant into
/// [`REMOTE`] (outside its lock: only the swap holds it).
fn refresh_remote() {
    let Some(dp) = PARTICIPANT.get() else {
        return;
    };
    let topics: std::collections::BTreeSet<String> = dp
        .discovered_readers()
        .into_iter()
        .map(|d| d.subscription_topic_data.topic_name().clone())
        .collect();
    let at = now_ns();
    let mut r = REMOTE.lock().expect("remote readers lock");
    r.topics = topics;
    REMOTE_AT_NS.store(at, Ordering::Release);
}

/// A publisher's last answer of [`has_remote_reader`]: the
/// [`REMOTE_AT_NS`] of the set it came from (shifted left by one) and the
/// answer (bit 0); `u64::MAX`: none yet.
struct RemoteCache(AtomicU64);

impl RemoteCache {
    fn new() -> RemoteCache {
        RemoteCache(AtomicU64::new(u64::MAX))
    }
}

/// Whether a reader outside this participant subscribes to the DDS topic
/// `dds` ([`dds_topic`]; the participant's discovery database, read every
/// 200 ms by the thread of [`set_participant`], the answer kept per
/// publisher until the next read), or None if the bus has no participant.
fn has_remote_reader(dds: &str, cache: &RemoteCache) -> Option<bool> {
    PARTICIPANT.get()?;
    let refresh_ns = REMOTE_REFRESH.as_nanos() as u64;
    let due = |at: u64| {
        at == u64::MAX
            || (!REFRESHER.load(Ordering::Acquire) && now_ns().saturating_sub(at) > refresh_ns)
    };
    if due(REMOTE_AT_NS.load(Ordering::Acquire)) {
        let _one = REFRESHING.lock().expect("refresh lock");
        // Another publisher may have read it meanwhile.
        if due(REMOTE_AT_NS.load(Ordering::Acquire)) {
            refresh_remote();
        }
    }
    // The set's time before the lookup: an answer from a newer set under
    // an older tag only costs one more lookup, never a stale answer.
    let set_at = REMOTE_AT_NS.load(Ordering::Acquire);
    let c = cache.0.load(Ordering::Relaxed);
    if c != u64::MAX && c >> 1 == set_at {
        return Some(c & 1 == 1);
    }
    let r = REMOTE.lock().expect("remote readers lock");
    let v = r.topics.contains(dds);
    cache.0.store(set_at << 1 | v as u64, Ordering::Relaxed);
    Some(v)
}

/// One read of the database at a time from the publishes.
static REFRESHING: Mutex<()> = Mutex::new(());

pub fn enabled() -> bool {
    BUS.get().is_some()
}

/// Whether the bus is on for topic `name` (all topics in a container;
/// in a process hosting part of the graph, those of [`enable_only`]).
pub fn enabled_for(name: &str) -> bool {
    BUS.get()
        .is_some_and(|b| b.only.as_ref().is_none_or(|t| t.contains(name)))
}

/// Whether a topic of this QoS goes through the bus when it is on: inputs
/// users give from outside (commands) stay on DDS.
fn local(name: &str, qos: QosClass) -> bool {
    enabled_for(name) && qos != QosClass::Command
}

fn channel<M: RosMsg>(name: &str, depth: usize) -> Arc<Mutex<Channel<M>>> {
    let bus = BUS.get().expect("bus enabled");
    let mut t = bus.topics.lock().expect("bus lock");
    let entry = t
        .entry((name.to_string(), TypeId::of::<M>()))
        .or_insert_with(|| {
            Arc::new(Mutex::new(Channel::<M>::new(depth))) as Arc<dyn Any + Send + Sync>
        })
        .clone();
    entry
        .downcast::<Mutex<Channel<M>>>()
        .expect("one type per key")
}

fn depth(qos: QosClass) -> usize {
    match qos {
        QosClass::Step | QosClass::Diagnostics => 64,
        QosClass::Deliveries => 1024,
        QosClass::Clock => 1,
        QosClass::Command => 16,
    }
}

/// A publisher: DDS, plus the bus in a container.
pub struct Pub<M: RosMsg> {
    pub dds: Arc<Publisher<M>>,
    local: Option<Arc<Mutex<Channel<M>>>>,
    /// Its number on the bus ([`Origin::Bus`]).
    id: u64,
    /// Its DDS topic name, for [`has_remote_reader`] at each publish.
    dds_name: String,
    remote: RemoteCache,
}

impl<M: RosMsg> Pub<M> {
    pub fn new(dds: Publisher<M>, name: &str, qos: QosClass) -> Pub<M> {
        let local = local(name, qos).then(|| channel::<M>(name, depth(qos)));
        let dds = Arc::new(dds);
        crate::run::register_writer(Arc::new(Writer {
            dds: dds.clone(),
            name: name.to_string(),
        }));
        Pub {
            dds,
            local,
            id: NEXT_PUB.fetch_add(1, Ordering::Relaxed),
            dds_name: dds_topic(name),
            remote: RemoteCache::new(),
        }
    }

    /// Publishes; counts under `messages_out` (failures `publish_errors`).
    pub fn publish(&self, node: &Node, counters: &mut Counters, m: M) {
        counters.message_out();
        if let Some(ch) = &self.local {
            // In the container, DDS only carries it to readers outside.
            let via_dds = BUS.get().is_some_and(|b| b.dds_always)
                || has_remote_reader(&self.dds_name, &self.remote)
                    .unwrap_or_else(|| self.dds.get_subscription_count(node) > 0);
            let mut c = ch.lock().expect("channel lock");
            // The history's oldest message goes now; its memory takes the
            // first subscriber's copy (`clone_from` reuses its vectors).
            let mut spare = c.evict();
            c.subs.retain(|s| {
                let Some(inbox) = s.upgrade() else {
                    return false;
                };
                let copy = match spare.take() {
                    Some((mut old, _)) => {
                        old.clone_from(&m);
                        old
                    }
                    None => m.clone(),
                };
                inbox.push((copy, self.id));
                true
            });
            if !via_dds {
                // The message itself: DDS does not need it.
                c.keep((m, self.id));
                return;
            }
            c.keep((m.clone(), self.id));
        }
        if let Err(e) = self.dds.publish(m) {
            counters.inc("publish_errors");
            log::warn!("publish failed: {e:?}");
        }
    }
}

/// A publisher's DDS writer as [`crate::run::flushed`] waits for it.
struct Writer<M: RosMsg> {
    dds: Arc<Publisher<M>>,
    name: String,
}

impl<M: RosMsg> crate::run::Flush for Writer<M> {
    fn topic(&self) -> &str {
        &self.name
    }
    fn acknowledged(&self) -> std::pin::Pin<Box<dyn std::future::Future<Output = ()> + '_>> {
        Box::pin(async move {
            let _ = self.dds.async_wait_for_acknowledgments().await;
        })
    }
}

/// A subscription: DDS, or the bus in a container.
pub struct Sub<M: RosMsg> {
    dds: Option<Subscription<M>>,
    local: Mutex<Option<Receiver<M>>>,
}

impl<M: RosMsg> Sub<M> {
    /// `dds` is only used when the topic does not go through the bus.
    pub fn new(
        dds: impl FnOnce() -> Result<Subscription<M>, String>,
        name: &str,
        qos: QosClass,
    ) -> Result<Sub<M>, String> {
        if local(name, qos) {
            let ch = channel::<M>(name, depth(qos));
            let inbox = Inbox::new();
            let mut c = ch.lock().expect("channel lock");
            for m in &c.history {
                inbox.push(m.clone());
            }
            c.subs.push(Arc::downgrade(&inbox));
            Ok(Sub {
                dds: None,
                local: Mutex::new(Some(Receiver { inbox })),
            })
        } else {
            Ok(Sub {
                dds: Some(dds()?),
                local: Mutex::new(None),
            })
        }
    }

    /// The bus's messages, owning the subscription (dropped, it leaves the
    /// bus); None if the topic goes over DDS.
    pub fn into_local_stream(self) -> Option<impl Stream<Item = M> + 'static> {
        let rx = self.local.into_inner().expect("sub lock")?;
        Some(futures::stream::unfold(rx, |mut rx| async move {
            rx.recv().await.map(|(m, _)| (m, rx))
        }))
    }

    /// How many writers the DDS reader has matched (`node` must be the one
    /// that created it); None on the bus.
    pub fn publisher_count(&self, node: &Node) -> Option<usize> {
        self.dds.as_ref().map(|d| d.get_publisher_count(node))
    }

    /// The messages, as the DDS stream gives them: `Ok((message, ()))`.
    /// Call once.
    pub fn stream(&self) -> impl Stream<Item = Result<(M, ()), String>> + '_ {
        self.stream_from().map(|r| r.map(|(m, _)| (m, ())))
    }

    /// The messages with their writers. Call once (or [`Sub::stream`]).
    pub fn stream_from(&self) -> impl Stream<Item = Result<(M, Origin), String>> + '_ {
        let rx = self.local.lock().expect("sub lock").take();
        match (&self.dds, rx) {
            (Some(d), _) => d
                .async_stream()
                .map(|r| {
                    r.map(|(m, info)| {
                        let w = u128::from_be_bytes(info.publisher_gid().to_bytes16());
                        (m, Origin::Dds(w))
                    })
                    .map_err(|e| format!("{e:?}"))
                })
                .left_stream(),
            (None, Some(rx)) => futures::stream::unfold(rx, |mut rx| async move {
                rx.recv()
                    .await
                    .map(|(m, id)| (Ok((m, Origin::Bus(id))), rx))
            })
            .right_stream()
            .right_stream(),
            (None, None) => futures::stream::pending().left_stream().right_stream(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ros_topic_is_its_dds_topic_under_rt() {
        assert_eq!(super::dds_topic("/follower_1/state"), "rt/follower_1/state");
        assert_eq!(super::dds_topic("/clock"), "rt/clock");
    }

    /// A history never grows while the run goes: it has its depth from
    /// the start, and keeps to it.
    #[test]
    fn a_channels_history_has_its_whole_depth_from_the_start() {
        let mut c = Channel::<(u64, [f64; 8])>::new(1024);
        let cap = c.history.capacity();
        assert!(cap >= 1024, "capacity {cap}");
        for k in 0..3000u64 {
            c.keep(((k, [0.0; 8]), 0));
        }
        assert_eq!(c.history.len(), 1024);
        assert_eq!(c.history.capacity(), cap);
        assert_eq!(c.history.front().map(|m| m.0 .0), Some(3000 - 1024));
    }

    /// A subscriber that keeps up never grows its queue (tokio's channel
    /// took a new block at every 32nd message until it could reuse one);
    /// one that falls behind keeps every message, in order.
    #[test]
    fn an_inbox_that_keeps_up_keeps_its_room_and_one_behind_loses_nothing() {
        let inbox = Inbox::<Vec<f64>>::new();
        let room = inbox.queue.lock().unwrap().capacity();
        assert!(room >= INBOX_ROOM);
        for k in 0..1000u64 {
            inbox.push((vec![k as f64; 4], k));
            assert_eq!(inbox.pop().map(|m| m.1), Some(k));
        }
        assert_eq!(inbox.queue.lock().unwrap().capacity(), room);
        for k in 0..100u64 {
            inbox.push((vec![], k));
        }
        let got: Vec<u64> = std::iter::from_fn(|| inbox.pop().map(|m| m.1)).collect();
        assert_eq!(got, (0..100).collect::<Vec<_>>());
    }

    /// A receiver waits for its publisher on another thread and is woken;
    /// dropped, its publishers can no longer reach it.
    #[test]
    fn a_receiver_is_woken_by_a_publish_from_another_thread() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let inbox = Inbox::<u32>::new();
        let weak = Arc::downgrade(&inbox);
        let mut rx = Receiver { inbox };
        let sender = weak.clone();
        let t = std::thread::spawn(move || {
            for i in 0..500u32 {
                if i % 50 == 0 {
                    std::thread::sleep(std::time::Duration::from_millis(2));
                }
                sender.upgrade().expect("receiver alive").push((i, 7));
            }
        });
        let got = rt.block_on(async {
            let mut got = Vec::new();
            while got.len() < 500 {
                let (m, from) = rx.recv().await.expect("a message");
                assert_eq!(from, 7);
                got.push(m);
            }
            got
        });
        t.join().unwrap();
        assert_eq!(got, (0..500).collect::<Vec<_>>());
        drop(rx);
        assert!(weak.upgrade().is_none());
    }

    /// Once the bus has its participant, a thread of its own reads the
    /// discovery database, again every refresh, without a publish asking.
    #[test]
    fn the_participants_readers_are_read_by_a_thread_of_their_own() {
        // A domain of its own (the integration tests take 1..=101).
        let dp = ros2_client::dds::rustdds::DomainParticipant::new(213).expect("participant");
        set_participant(dp);
        assert!(REFRESHER.load(Ordering::Acquire));
        let wait = |f: &dyn Fn(u64) -> bool| {
            let t0 = std::time::Instant::now();
            loop {
                let at = REMOTE_AT_NS.load(Ordering::Acquire);
                if f(at) {
                    return at;
                }
                assert!(t0.elapsed().as_secs() < 30, "no read in 30 s");
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
        };
        let first = wait(&|at| at != u64::MAX);
        let second = wait(&|at| at != first);
        assert!(second > first);
    }
}
