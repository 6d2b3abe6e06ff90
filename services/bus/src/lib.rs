//! Zenoh glue shared by every wrenchflow service: the usual Zenoh CLI flags, session
//! opening, typed publish/subscribe of protobuf samples, liveliness tokens and the
//! status every stage reports. Algorithms never see Zenoh; services are thin shells
//! around `wrenchflow-core` built from these pieces.

pub mod args;
pub mod inbox;
pub mod secure;
pub mod serve;
pub mod status;
pub mod swap;

pub use args::{exit_code, init_tracing, ZenohArgs};
pub use inbox::{Admitted, Inbox};
pub use serve::{serve, spawn_thread, Node, Service, StageThread};
pub use status::{StatusHandle, StatusReporter};
pub use tokio_util::sync::CancellationToken;
pub use wrenchflow_core;
pub use wrenchflow_core::stage::RobotArgs;
pub use zenoh;

use prost::Message;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Session;

/// Decodes a protobuf sample; the error names the key expression it came from.
pub fn decode<M: Message + Default>(key: &str, payload: &[u8]) -> Result<M, String> {
    M::decode(payload).map_err(|e| format!("malformed sample on {key}: {e}"))
}

/// How a stream is published. Between stages the data and safety paths block rather
/// than drop: a dropped sample would be a silent gap, and `run` compares the graph with
/// the offline estimate sample for sample. No *reader* can hold a stage up, though: the
/// hub drops for every link it serves ([`HUB_EGRESS_DROP`]), so a slow client of the hub
/// loses its own samples, seen as gaps in their sequence numbers (docs/security.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Qos {
    /// Samples of the data path: reliable, blocking on congestion, data priority.
    Data,
    /// Stop orders and safety events: reliable, blocking, real-time priority, sent at once.
    Safety,
    /// The safety monitor's per-sample state, its heartbeat: sent at once, one priority
    /// below `Safety` so a stop order overtakes a queue of states, and dropped rather than
    /// blocking on a congested link — the next state replaces it, and a slow reader (a
    /// dashboard, a laptop) must not hold the monitor back. A drive whose link drops them
    /// all holds on its own watchdog.
    Heartbeat,
    /// Status and monitoring: background priority.
    Background,
}

/// A typed publisher of protobuf samples on one key expression.
pub struct Pub {
    inner: zenoh::pubsub::Publisher<'static>,
}

impl Pub {
    pub async fn declare(session: &Session, key: String, qos: Qos) -> anyhow::Result<Self> {
        let (cc, prio) = match qos {
            Qos::Data => (CongestionControl::Block, Priority::DataHigh),
            Qos::Safety => (CongestionControl::Block, Priority::RealTime),
            Qos::Heartbeat => (CongestionControl::Drop, Priority::InteractiveHigh),
            Qos::Background => (CongestionControl::Drop, Priority::Background),
        };
        let inner = session
            .declare_publisher(key.clone())
            .congestion_control(cc)
            .priority(prio)
            .express(matches!(qos, Qos::Safety | Qos::Heartbeat))
            .await
            .map_err(|e| anyhow::anyhow!("declaring publisher on {key}: {e}"))?;
        Ok(Pub { inner })
    }

    /// Encodes and publishes; the encoded buffer moves into the sample (one allocation,
    /// no copy).
    pub async fn put<M: Message>(&mut self, msg: &M) -> anyhow::Result<()> {
        self.inner.put(msg.encode_to_vec()).await.map_err(|e| anyhow::anyhow!("publishing on {}: {e}", self.inner.key_expr()))
    }

    /// Publishes bytes as they are (the latency bench's relays: no message, the same QoS).
    pub async fn put_bytes(&mut self, bytes: Vec<u8>) -> anyhow::Result<()> {
        self.inner.put(bytes).await.map_err(|e| anyhow::anyhow!("publishing on {}: {e}", self.inner.key_expr()))
    }

    pub fn key(&self) -> &str {
        self.inner.key_expr().as_str()
    }
}

/// The hub's QoS overwrite (Zenoh `qos/network`): everything it forwards drops, never
/// blocks, when a link's queue is full. One client that stops reading would otherwise
/// stall the hub's reading of every other link (Zenoh's `Block` waits up to 5 s per
/// message), and through it the publishers that feed it.
pub const HUB_EGRESS_DROP: &str =
    r#"[{"id":"hub-egress-drop","messages":["put","delete"],"flows":["egress"],"overwrite":{"congestion_control":"drop"}}]"#;

/// One received sample, its payload copied out of Zenoh's receive buffer.
pub struct Received {
    key_expr: zenoh::key_expr::KeyExpr<'static>,
    payload: zenoh::bytes::ZBytes,
    timestamp: Option<zenoh::time::Timestamp>,
}

impl Received {
    pub fn key_expr(&self) -> &zenoh::key_expr::KeyExpr<'static> {
        &self.key_expr
    }
    pub fn payload(&self) -> &zenoh::bytes::ZBytes {
        &self.payload
    }
    /// The publisher's timestamp, when its session stamps samples.
    pub fn timestamp(&self) -> Option<&zenoh::time::Timestamp> {
        self.timestamp.as_ref()
    }
}

/// A subscription with a deep FIFO: at 1–4 kHz a slow consumer must see back-pressure,
/// not losses, so the queue holds seconds of samples. Each queued sample owns a copy of
/// its payload: a Zenoh sample kept in a queue pins the whole receive batch it came in,
/// so a consumer that fell behind for a moment held a batch per sample (the 4 kHz soak
/// saw a stage grow by ~100 MB after one stall; `wrenchflow bench soak`).
pub struct Subscription {
    rx: flume::Receiver<Received>,
    dropped: std::sync::Arc<std::sync::atomic::AtomicU64>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Subscription {
    /// The next sample; an error once the subscription is gone.
    pub async fn recv_async(&self) -> Result<Received, flume::RecvError> {
        self.rx.recv_async().await
    }
    /// A queued sample if any (`Ok(None)`: none now); an error once the subscription is gone.
    pub fn try_recv(&self) -> Result<Option<Received>, flume::RecvError> {
        match self.rx.try_recv() {
            Ok(r) => Ok(Some(r)),
            Err(flume::TryRecvError::Empty) => Ok(None),
            Err(flume::TryRecvError::Disconnected) => Err(flume::RecvError::Disconnected),
        }
    }
    /// Samples a [`subscribe_latest`] queue dropped, oldest first, so far (0 for a
    /// blocking one).
    pub fn dropped(&self) -> u64 {
        self.dropped.load(std::sync::atomic::Ordering::Relaxed)
    }
}

/// Depth of a [`Subscription`]'s FIFO.
pub const SUBSCRIPTION_DEPTH: usize = 16384;

/// What a full subscription queue does with the next sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Full {
    /// Blocks Zenoh's receive thread: back-pressure, as Zenoh's own FIFO does.
    Block,
    /// Drops the oldest queued sample, counted.
    DropOldest,
}

pub async fn subscribe(session: &Session, key: String) -> anyhow::Result<Subscription> {
    subscribe_all(session, &[key]).await
}

/// One subscription per key expression, merged into one FIFO in arrival order.
pub async fn subscribe_all(session: &Session, keys: &[String]) -> anyhow::Result<Subscription> {
    subscribe_with(session, keys, SUBSCRIPTION_DEPTH, Full::Block).await
}

/// A subscription that holds at most the newest `depth` samples: when full it drops the
/// oldest, counted ([`Subscription::dropped`]) and logged at each new power of two. For an
/// input whose late samples are worth nothing because another input carries the same
/// values in order — never for a stream that must be lossless. Its memory is bounded by
/// `depth` whatever the backlog, and it never holds the publisher back.
pub async fn subscribe_latest(session: &Session, key: String, depth: usize) -> anyhow::Result<Subscription> {
    subscribe_with(session, &[key], depth.max(1), Full::DropOldest).await
}

async fn subscribe_with(session: &Session, keys: &[String], depth: usize, full: Full) -> anyhow::Result<Subscription> {
    use std::sync::atomic::Ordering::Relaxed;
    let (tx, rx) = flume::bounded(depth);
    let dropped = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let mut subscribers = Vec::with_capacity(keys.len());
    // The deepest the queue has been: a new power of two from 256 up is logged, so a
    // stage that fell behind its input says so, and by how much.
    let high_water = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let names = keys.join(", ");
    for key in keys {
        let tx = tx.clone();
        // The callback takes the oldest sample off a full drop-oldest queue itself.
        let oldest = rx.clone();
        let (high_water, dropped) = (high_water.clone(), dropped.clone());
        let names = names.clone();
        let received = std::sync::atomic::AtomicU64::new(0);
        let subscriber = session
            .declare_subscriber(key.clone())
            .callback(move |s: zenoh::sample::Sample| {
                let payload = zenoh::bytes::ZBytes::from(s.payload().to_bytes().into_owned());
                let mut r = Received { key_expr: s.key_expr().clone().into_owned(), payload, timestamp: s.timestamp().copied() };
                match full {
                    Full::Block => {
                        let _ = tx.send(r);
                    }
                    Full::DropOldest => {
                        while let Err(flume::TrySendError::Full(back)) = tx.try_send(r) {
                            // The consumer may have taken it meanwhile: then nothing is dropped.
                            if oldest.try_recv().is_ok() {
                                let n = dropped.fetch_add(1, Relaxed) + 1;
                                if n.is_power_of_two() {
                                    tracing::info!(
                                        dropped = n,
                                        "{n} samples of {names} dropped, oldest first: this stage fell behind its input"
                                    );
                                }
                            }
                            r = back;
                        }
                    }
                }
                // `len` takes the channel's lock again: looked at every 64th sample only.
                if !received.fetch_add(1, Relaxed).is_multiple_of(64) {
                    return;
                }
                let depth = tx.len();
                if depth >= 256 {
                    // The largest power of two reached (the queue may pass one between two looks).
                    let level = 1usize << (usize::BITS - 1 - depth.leading_zeros());
                    if high_water.fetch_max(level, Relaxed) < level {
                        tracing::info!(depth = level, "{level} samples queued on {names}: this stage fell behind its input");
                    }
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("declaring subscriber on {key}: {e}"))?;
        subscribers.push(subscriber);
    }
    Ok(Subscription { rx, dropped, _subscribers: subscribers })
}

/// The keys of the liveliness tokens alive under `keyexpr`, as one query answers them.
pub async fn alive_tokens(session: &Session, keyexpr: &str, timeout: std::time::Duration) -> anyhow::Result<Vec<String>> {
    let replies =
        session.liveliness().get(keyexpr).timeout(timeout).await.map_err(|e| anyhow::anyhow!("liveliness query {keyexpr}: {e}"))?;
    let mut v = Vec::new();
    while let Ok(r) = replies.recv_async().await {
        if let Ok(s) = r.result() {
            v.push(s.key_expr().to_string());
        }
    }
    v.sort();
    v.dedup();
    Ok(v)
}

/// Refuses to start a [`Stage::UNIQUE`](wrenchflow_core::stage::Stage::UNIQUE) stage
/// when another instance of it is alive for the same robot, naming that one.
pub async fn refuse_second_instance(session: &Session, keys: &wrenchflow_core::keys::Keys, stage: &str) -> anyhow::Result<()> {
    // A session can open before its first link is up (Zenoh's scouting delay): a query
    // then reaches nobody. Wait for a peer or router first — a stage alone on the network
    // has nobody to collide with, and starts after the wait.
    let started = std::time::Instant::now();
    let connected_by = started + std::time::Duration::from_secs(10);
    // In a peer mesh the others' tokens come over the direct links gossip makes after
    // the first one: wait until the count of links has settled too.
    let (mut links, mut steady) = (0, 0);
    while std::time::Instant::now() < connected_by && steady < 3 {
        let info = session.info();
        let n = info.peers_zid().await.count() + info.routers_zid().await.count();
        steady = if n > 0 && n == links { steady + 1 } else { 0 };
        links = n;
        // No link at all after 3 s: alone (an in-process graph's own session, a first
        // stage up before its router).
        if n == 0 && started.elapsed() > std::time::Duration::from_secs(3) {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    // Two queries a little apart: a link that has just come up may not have brought the
    // tokens behind it yet.
    for wait in [std::time::Duration::from_millis(250), std::time::Duration::from_millis(500)] {
        let running = alive_tokens(session, &keys.alive(stage, "*"), wait).await?;
        if let Some(other) = running.first() {
            anyhow::bail!(
                "another {stage} is already running for robot {} ({other} is alive): a robot has one {stage}; \
                 stop that one first, or give this graph another --name",
                keys.robot()
            );
        }
    }
    Ok(())
}

/// Declares this stage's liveliness token `wf/{robot}/alive/{stage}/{instance}`; the
/// token vanishes when the process dies, which is how the safety monitor sees a lost stage.
pub async fn declare_alive(
    session: &Session,
    keys: &wrenchflow_core::keys::Keys,
    stage: &str,
    instance: &str,
) -> anyhow::Result<zenoh::liveliness::LivelinessToken> {
    let key = keys.alive(stage, instance);
    session.liveliness().declare_token(key.clone()).await.map_err(|e| anyhow::anyhow!("declaring liveliness token {key}: {e}"))
}

/// A query's or reply's payload as text; what is not UTF-8 is named by its size.
pub fn text(z: &zenoh::bytes::ZBytes) -> String {
    match z.try_to_string() {
        Ok(s) => s.into_owned(),
        Err(_) => format!("<{} bytes, not UTF-8>", z.len()),
    }
}

/// Waits until Ctrl-C / SIGTERM and cancels the token: how every `main` shuts down.
pub fn cancel_on_signal(token: CancellationToken) {
    tokio::spawn(async move {
        #[cfg(unix)]
        {
            let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = async { match term.as_mut() { Some(t) => { t.recv().await; } None => std::future::pending::<()>().await } } => {}
            }
        }
        #[cfg(not(unix))]
        {
            let _ = tokio::signal::ctrl_c().await;
        }
        token.cancel();
    });
}

/// Opens the Zenoh session described by the flags.
pub async fn open_session(args: &ZenohArgs) -> anyhow::Result<Session> {
    let config = args.to_config()?;
    zenoh::open(config).await.map_err(|e| anyhow::anyhow!("opening Zenoh session: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A session of its own, reachable by nothing (no scouting, no listener, no connect).
    async fn alone() -> Session {
        let mut c = zenoh::Config::default();
        c.insert_json5("scouting/multicast/enabled", "false").unwrap();
        c.insert_json5("listen/endpoints", "[]").unwrap();
        zenoh::open(c).await.unwrap()
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn subscribe_all_merges_its_keys_in_arrival_order_with_owned_payloads() {
        let s = alone().await;
        let sub = subscribe_all(&s, &["wf/t/a".to_string(), "wf/t/b/**".to_string()]).await.unwrap();
        for (k, key) in ["wf/t/a", "wf/t/b/x", "wf/t/c", "wf/t/a"].iter().enumerate() {
            s.put(*key, vec![k as u8; 3]).await.unwrap();
        }
        let mut got = Vec::new();
        while got.len() < 3 {
            let r = tokio::time::timeout(std::time::Duration::from_secs(5), sub.recv_async()).await.unwrap().unwrap();
            got.push((r.key_expr().as_str().to_string(), r.payload().to_bytes().into_owned()));
        }
        assert_eq!(got, [("wf/t/a".to_string(), vec![0; 3]), ("wf/t/b/x".to_string(), vec![1; 3]), ("wf/t/a".to_string(), vec![3; 3])]);
        assert!(matches!(sub.try_recv(), Ok(None)), "wf/t/c is not subscribed");
    }
}
