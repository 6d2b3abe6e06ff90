//! The safety monitor's service, in-process, against real Zenoh sessions on loopback
//! (peer mode, explicit tcp/127.0.0.1 endpoints, no scouting): fake wrench samples in,
//! stop orders, acks, resets and liveliness over the bus.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use prost::Message;
use wrenchflow_bus::{open_session, CancellationToken, ZenohArgs};
use wrenchflow_core::keys::Keys;
use wrenchflow_core::msg::{Header, SafetyMode, SafetyState, StopAck, StopCause, StopCommand, Wrench};
use wrenchflow_safety_monitor::{reset, run, SafetyConfig};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Session;

const STAGES: [&str; 4] = ["drive-bridge", "dynamics", "wrench-mapper", "estimator"];

/// A free loopback port (the OS picks it, so concurrent tests do not collide).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn ep(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

struct Bench {
    robot: String,
    keys: Keys,
    test: Session,
    shutdown: CancellationToken,
    monitor: tokio::task::JoinHandle<anyhow::Result<()>>,
    tokens: Vec<(String, zenoh::liveliness::LivelinessToken)>,
    stop_sub: Subscriber<FifoChannelHandler<Sample>>,
    state_sub: Subscriber<FifoChannelHandler<Sample>>,
    events_sub: Subscriber<FifoChannelHandler<Sample>>,
    /// Force the background publisher sends (f64 bits); publishing stops when `pause`.
    force: Arc<AtomicU64>,
    pause: Arc<AtomicBool>,
}

impl Bench {
    /// A monitor for `robot` with the stages' tokens declared *before* it starts (so the
    /// liveliness history is what tells it they are up), and a 1 kHz wrench publisher.
    async fn start(robot: &str) -> Bench {
        let (pm, pt) = (free_port(), free_port());
        let test = open_session(&ZenohArgs::loopback(&[ep(pt)], &[])).await.unwrap();
        let keys = Keys::new(robot);
        let mut tokens = Vec::new();
        for s in STAGES {
            tokens.push((s.to_string(), test.liveliness().declare_token(keys.alive(s, "test")).await.unwrap()));
        }
        let sub = |k: String| {
            let test = test.clone();
            async move { test.declare_subscriber(k).with(zenoh::handlers::FifoChannel::new(100_000)).await.unwrap() }
        };
        let stop_sub = sub(keys.safety_stop()).await;
        let state_sub = sub(keys.safety_state()).await;
        let events_sub = sub(keys.safety_events()).await;

        let monitor_session = open_session(&ZenohArgs::loopback(&[ep(pm)], &[ep(pt)])).await.unwrap();
        let shutdown = CancellationToken::new();
        let config = SafetyConfig::new(robot);
        let monitor = tokio::spawn(run(monitor_session, config, shutdown.clone()));

        // Up when its token is visible; a short settle lets its subscriptions propagate.
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let replies = test.liveliness().get(keys.alive("safety-monitor", "*")).await.unwrap();
            if let Ok(r) = replies.recv_async().await {
                if r.result().is_ok() {
                    break;
                }
            }
            assert!(Instant::now() < deadline, "the safety monitor did not come up");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        tokio::time::sleep(Duration::from_millis(300)).await;

        let force = Arc::new(AtomicU64::new(0f64.to_bits()));
        let pause = Arc::new(AtomicBool::new(false));
        {
            let (test, force, pause, robot, shutdown) = (test.clone(), force.clone(), pause.clone(), robot.to_string(), shutdown.clone());
            let key = keys.wrench();
            tokio::spawn(async move {
                let publisher = test.declare_publisher(key).await.unwrap();
                let mut tick = tokio::time::interval(Duration::from_millis(1));
                let mut seq = 0u64;
                while !shutdown.is_cancelled() {
                    tick.tick().await;
                    if pause.load(Ordering::SeqCst) {
                        continue;
                    }
                    seq += 1;
                    let f = f64::from_bits(force.load(Ordering::SeqCst));
                    let w = Wrench {
                        header: Some(Header::source(&robot, seq, 0, seq as f64 * 1e-3)),
                        estimator_id: "m1".into(),
                        active: true,
                        wrench: vec![0.0, 0.0, f, 0.0, 0.0, 0.0],
                        ..Default::default()
                    };
                    let _ = publisher.put(w.encode_to_vec()).await;
                }
            });
        }
        Bench { robot: robot.to_string(), keys, test, shutdown, monitor, tokens, stop_sub, state_sub, events_sub, force, pause }
    }

    fn set_force(&self, f: f64) {
        self.force.store(f.to_bits(), Ordering::SeqCst);
    }

    async fn ack(&self, stop_id: u64, holding: bool) {
        let a = StopAck { stop_id, holding, time_ns: 0 };
        self.test.put(self.keys.safety_ack(), a.encode_to_vec()).await.unwrap();
    }

    /// Stop orders received within `window`.
    async fn stops_within(&self, window: Duration) -> Vec<StopCommand> {
        let end = Instant::now() + window;
        let mut v = Vec::new();
        while let Ok(Ok(s)) = tokio::time::timeout_at(end.into(), self.stop_sub.recv_async()).await {
            v.push(StopCommand::decode(&*s.payload().to_bytes()).unwrap());
        }
        v
    }

    /// The first stop order matching `pred` within `timeout`.
    async fn wait_stop(&self, timeout: Duration, pred: impl Fn(&StopCommand) -> bool) -> StopCommand {
        let end = Instant::now() + timeout;
        loop {
            match tokio::time::timeout_at(end.into(), self.stop_sub.recv_async()).await {
                Ok(Ok(s)) => {
                    let c = StopCommand::decode(&*s.payload().to_bytes()).unwrap();
                    if pred(&c) {
                        return c;
                    }
                }
                _ => panic!("no matching stop order within {timeout:?}"),
            }
        }
    }

    fn drain(&self, sub: &Subscriber<FifoChannelHandler<Sample>>) -> Vec<SafetyState> {
        let mut v = Vec::new();
        while let Ok(Some(s)) = sub.try_recv() {
            v.push(SafetyState::decode(&*s.payload().to_bytes()).unwrap());
        }
        v
    }

    async fn finish(self) {
        self.shutdown.cancel();
        let r = tokio::time::timeout(Duration::from_secs(5), self.monitor).await.expect("monitor ends on shutdown");
        r.unwrap().unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn force_above_the_limit_stops_repeats_until_acked_and_resets_only_when_clear() {
    let b = Bench::start("sm_force").await;
    b.set_force(10.0);
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(b.stops_within(Duration::from_millis(50)).await.is_empty(), "no stop below the limit");
    let states = b.drain(&b.state_sub);
    assert!(states.len() > 50, "a state for every sample and every heartbeat: {}", states.len());
    assert!(states.iter().all(|s| s.mode == SafetyMode::Running as i32));
    assert!(states.iter().any(|s| (s.force_norm - 10.0).abs() < 1e-9 && s.force_limit == 35.0 && s.region == "neck_front"));

    // Above 35 N: the stop latches and its order repeats (~every 10 ms) while unacked.
    b.set_force(50.0);
    let first = b.wait_stop(Duration::from_secs(2), |c| c.stop).await;
    assert_eq!((first.stop_id, first.cause), (1, StopCause::ForceLimit as i32));
    assert!(first.detail.contains("50.0 N"), "{}", first.detail);
    let repeats = b.stops_within(Duration::from_millis(100)).await;
    assert!(repeats.len() >= 4, "the order repeats until acknowledged: {} repeats", repeats.len());
    assert!(repeats.iter().all(|c| c.stop && c.stop_id == 1));

    // Reset refused while the force is still high (and before the ack).
    let err = reset(&b.test, &b.robot, "operator checked").await.unwrap_err().to_string();
    assert!(err.contains("force still at or above the limit"), "{err}");
    assert!(err.contains("not yet acknowledged"), "{err}");

    b.ack(1, true).await;
    tokio::time::sleep(Duration::from_millis(50)).await;
    let _ = b.stops_within(Duration::from_millis(1)).await;
    assert!(b.stops_within(Duration::from_millis(100)).await.is_empty(), "no more repeats after the ack");
    let states = b.drain(&b.state_sub);
    let last = states.last().unwrap();
    assert_eq!((last.mode, last.stop_id, last.acknowledged), (SafetyMode::ProtectiveStop as i32, 1, true));

    let err = reset(&b.test, &b.robot, "operator checked").await.unwrap_err().to_string();
    assert!(err.contains("force still"), "{err}");
    assert!(!err.contains("acknowledged"), "{err}");

    // Force gone: the reset is granted and the release order repeats until acked.
    b.set_force(2.0);
    tokio::time::sleep(Duration::from_millis(50)).await;
    let reply = reset(&b.test, &b.robot, "operator checked").await.unwrap();
    assert_eq!(reply, "reset: operator checked");
    let release = b.wait_stop(Duration::from_secs(1), |c| !c.stop).await;
    assert_eq!((release.stop_id, release.cause), (1, StopCause::Reset as i32));
    assert!(b.stops_within(Duration::from_millis(60)).await.iter().filter(|c| !c.stop).count() >= 3);
    b.ack(1, false).await;
    tokio::time::sleep(Duration::from_millis(50)).await;
    let _ = b.stops_within(Duration::from_millis(1)).await;
    assert!(b.stops_within(Duration::from_millis(100)).await.is_empty());
    let states = b.drain(&b.state_sub);
    assert_eq!(states.last().unwrap().mode, SafetyMode::Running as i32);
    assert_eq!(reset(&b.test, &b.robot, "again").await.unwrap(), "not stopped: nothing to reset");

    // Every event was published: the stop, two refusals, the reset.
    let causes: Vec<i32> = b.drain(&b.events_sub).iter().map(|s| s.last_event.as_ref().unwrap().cause).collect();
    assert_eq!(
        causes,
        vec![StopCause::ForceLimit as i32, StopCause::ResetRefused as i32, StopCause::ResetRefused as i32, StopCause::Reset as i32]
    );

    // A second stop gets the next id.
    b.set_force(80.0);
    let second = b.wait_stop(Duration::from_secs(2), |c| c.stop).await;
    assert_eq!(second.stop_id, 2);
    b.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_silent_wrench_stream_stops() {
    let b = Bench::start("sm_silence").await;
    b.set_force(1.0);
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(b.stops_within(Duration::from_millis(20)).await.is_empty());
    b.pause.store(true, Ordering::SeqCst);
    let silenced = Instant::now();
    let c = b.wait_stop(Duration::from_secs(2), |c| c.stop).await;
    assert_eq!(c.cause, StopCause::StaleInput as i32, "{}", c.detail);
    // Deadline 50 ms, checked every 10 ms heartbeat (generous bound for a loaded host).
    assert!(silenced.elapsed() < Duration::from_millis(500), "{:?}", silenced.elapsed());
    // While silent a reset is refused for staleness.
    b.ack(c.stop_id, true).await;
    tokio::time::sleep(Duration::from_millis(50)).await;
    let err = reset(&b.test, &b.robot, "try").await.unwrap_err().to_string();
    assert!(err.contains("stale"), "{err}");
    // Data again: granted.
    b.pause.store(false, Ordering::SeqCst);
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(reset(&b.test, &b.robot, "stream back").await.unwrap(), "reset: stream back");
    b.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn an_undeclared_stage_token_stops() {
    let mut b = Bench::start("sm_stage").await;
    b.set_force(1.0);
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(b.stops_within(Duration::from_millis(20)).await.is_empty(), "all stages seen through the history");
    let i = b.tokens.iter().position(|(s, _)| s == "dynamics").unwrap();
    let (_, token) = b.tokens.remove(i);
    token.undeclare().await.unwrap();
    let c = b.wait_stop(Duration::from_secs(3), |c| c.stop).await;
    assert_eq!(c.cause, StopCause::StageLost as i32);
    assert!(c.detail.contains("dynamics"), "{}", c.detail);
    b.ack(c.stop_id, true).await;
    tokio::time::sleep(Duration::from_millis(50)).await;
    let err = reset(&b.test, &b.robot, "x").await.unwrap_err().to_string();
    assert!(err.contains("required stage dynamics not alive"), "{err}");
    // The stage comes back: granted.
    let _t = b.test.liveliness().declare_token(b.keys.alive("dynamics", "again")).await.unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(reset(&b.test, &b.robot, "dynamics restarted").await.is_ok());
    b.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reset_without_a_monitor_is_an_error() {
    let s = open_session(&ZenohArgs::loopback(&[ep(free_port())], &[])).await.unwrap();
    let err = reset(&s, "nobody_here", "x").await.unwrap_err().to_string();
    assert!(err.contains("no safety monitor answered"), "{err}");
}
