//! `wrenchflow dashboard --listen ADDR`: a web page served by this process with live
//! plots of the graph, fed over a WebSocket. The server watches the graph with the same
//! [`Watch`] as `wrenchflow monitor` and pushes a frame ~30 times a second (the plots'
//! decimation happens here, not in the browser: a 1 kHz stream would swamp a page), plus
//! each safety event as it happens. A swap button on the page sends
//! `{"type":"swap","to":ID}`; the server turns it into the mapper's swap query and
//! returns the reply to that page.
//!
//! The page is plain HTML + JS drawing on <canvas>, embedded in the binary: no npm, no
//! build step, no files to install next to the binary.

use std::io::Write as _;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::State;
use axum::http::header;
use axum::response::{Html, IntoResponse};
use axum::routing::get;
use axum::Router;
use serde_json::{json, Value};
use wrenchflow_bus::CancellationToken;
use wrenchflow_core::keys::Keys;
use zenoh::Session;

use crate::monitor::{discover_robot, event_json, finite_or_null, Feed, Input, Watch};
use wrenchflow_core::sync::lock;

const PAGE: &str = include_str!("../assets/dashboard.html");
const SCRIPT: &str = include_str!("../assets/dashboard.js");

/// Frames per second pushed to every page.
pub const FRAME_HZ: f64 = 30.0;
/// Log-spaced latency histogram: 4 bins per decade from 10 µs to 100 ms, plus an
/// overflow bin.
const HIST_LO_US: f64 = 10.0;
const HIST_BINS_PER_DECADE: usize = 4;
const HIST_DECADES: usize = 4;

/// The usual Zenoh flags ([`wrenchflow_bus::ZenohArgs`]) but for the listen endpoint,
/// which is `--zenoh-listen` here: the dashboard's own `--listen ADDR` is the HTTP address.
#[derive(clap::Args, Clone, Debug, Default, PartialEq)]
pub struct DashboardZenohArgs {
    /// A Zenoh configuration file (JSON5).
    #[arg(short = 'c', long = "config", value_name = "FILE")]
    pub zenoh_config: Option<String>,
    /// The Zenoh session mode [default: peer].
    #[arg(short = 'm', long, value_enum)]
    pub mode: Option<wrenchflow_bus::args::Mode>,
    /// Zenoh endpoints to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(short = 'e', long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Zenoh endpoints to listen on (repeatable).
    #[arg(long = "zenoh-listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Disable multicast scouting (use explicit endpoints only).
    #[arg(long)]
    pub no_multicast_scouting: bool,
    /// Arbitrary Zenoh config changes as KEY:VALUE (VALUE is JSON5), repeatable.
    #[arg(long, value_name = "KEY:VALUE")]
    pub cfg: Vec<String>,
}

impl DashboardZenohArgs {
    pub fn into_zenoh_args(self) -> wrenchflow_bus::ZenohArgs {
        wrenchflow_bus::ZenohArgs {
            zenoh_config: self.zenoh_config,
            mode: self.mode,
            connect: self.connect,
            listen: self.listen,
            no_multicast_scouting: self.no_multicast_scouting,
            cfg: self.cfg,
        }
    }
}

#[derive(Debug, Clone)]
pub struct DashboardOptions {
    pub listen: SocketAddr,
    /// None: discover the one running robot.
    pub robot: Option<String>,
    /// How long a swap waits for the mapper's reply.
    pub swap_timeout: Duration,
}

struct App {
    session: Session,
    keys: Keys,
    watch: Arc<Mutex<Watch>>,
    frames: tokio::sync::broadcast::Sender<Arc<str>>,
}

/// Serves the dashboard until `shutdown`. Prints the URL once listening.
pub async fn dashboard(session: Session, opts: DashboardOptions, shutdown: CancellationToken) -> anyhow::Result<()> {
    let robot = match &opts.robot {
        Some(r) => r.clone(),
        None => discover_robot(&session, Duration::from_secs(10)).await?,
    };
    let keys = Keys::new(&robot);
    let mut feed = Feed::open(&session, &keys).await?;
    let watch = Arc::new(Mutex::new(Watch::new(&robot)));
    let (frames, _) = tokio::sync::broadcast::channel::<Arc<str>>(256);
    let app = Arc::new(App { session: session.clone(), keys, watch: watch.clone(), frames: frames.clone() });

    // The watch: every input applied as it arrives; events also go out at once.
    let events_tx = frames.clone();
    let w = watch.clone();
    let sd = shutdown.clone();
    let ingest = tokio::spawn(async move {
        loop {
            let input = tokio::select! { _ = sd.cancelled() => break, i = feed.recv() => i };
            let Some(input) = input else { break };
            if let Input::Event(s) = &input {
                if let Some(e) = &s.last_event {
                    let msg = json!({ "type": "event", "event": event_json(e) }).to_string();
                    let _ = events_tx.send(msg.into());
                }
            }
            let mut g = lock(&w);
            g.apply(input);
            // Drain what is queued under one lock: at 1 kHz, one lock per sample would
            // contend with the frame builder for nothing.
            while let Some(i) = feed.try_recv() {
                if let Input::Event(s) = &i {
                    if let Some(e) = &s.last_event {
                        let msg = json!({ "type": "event", "event": event_json(e) }).to_string();
                        let _ = events_tx.send(msg.into());
                    }
                }
                g.apply(i);
            }
            drop(g);
        }
    });

    // The decimator: one frame of the latest state every 1/FRAME_HZ.
    let w = watch.clone();
    let sd = shutdown.clone();
    let frames_tx = frames.clone();
    let ticker = tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / FRAME_HZ));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let started = Instant::now();
        let mut frame_no = 0u64;
        loop {
            tokio::select! { _ = sd.cancelled() => break, _ = tick.tick() => {} }
            if frames_tx.receiver_count() == 0 {
                continue;
            }
            frame_no += 1;
            let f = frame(&lock(&w), frame_no, started.elapsed().as_secs_f64());
            let _ = frames_tx.send(f.to_string().into());
        }
    });

    let router = Router::new()
        .route("/", get(index))
        .route("/dashboard.js", get(script))
        .route("/ws", get(ws_upgrade))
        .route("/api/state", get(state_json))
        .with_state(app.clone());
    let listener =
        tokio::net::TcpListener::bind(opts.listen).await.map_err(|e| anyhow::anyhow!("dashboard: listening on {}: {e}", opts.listen))?;
    let local = listener.local_addr()?;
    // stdout may be a closed pipe: the page is served either way.
    let _ = writeln!(std::io::stdout(), "dashboard for robot {robot}: http://{local}/");
    let swap_timeout = opts.swap_timeout;
    SWAP_TIMEOUT_MS.store(swap_timeout.as_millis() as u64, std::sync::atomic::Ordering::Relaxed);
    let sd = shutdown.clone();
    axum::serve(listener, router)
        .with_graceful_shutdown(async move { sd.cancelled().await })
        .await
        .map_err(|e| anyhow::anyhow!("dashboard server: {e}"))?;
    ingest.abort();
    ticker.abort();
    Ok(())
}

static SWAP_TIMEOUT_MS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(3000);

async fn index() -> Html<&'static str> {
    Html(PAGE)
}

async fn script() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "text/javascript; charset=utf-8")], SCRIPT)
}

async fn state_json(State(app): State<Arc<App>>) -> impl IntoResponse {
    let f = frame(&lock(&app.watch), 0, 0.0);
    ([(header::CONTENT_TYPE, "application/json")], f.to_string())
}

async fn ws_upgrade(ws: WebSocketUpgrade, State(app): State<Arc<App>>) -> impl IntoResponse {
    ws.on_upgrade(move |socket| client(socket, app))
}

/// One page: frames and events out, swap requests in.
async fn client(mut socket: WebSocket, app: Arc<App>) {
    let mut frames = app.frames.subscribe();
    let hello = {
        let w = lock(&app.watch);
        json!({
            "type": "hello",
            "robot": w.robot,
            "frame_hz": FRAME_HZ,
            "events": w.events.iter().map(event_json).collect::<Vec<_>>(),
        })
    };
    if socket.send(Message::Text(hello.to_string().into())).await.is_err() {
        return;
    }
    let (reply_tx, mut reply_rx) = tokio::sync::mpsc::channel::<String>(16);
    loop {
        tokio::select! {
            f = frames.recv() => match f {
                Ok(f) => {
                    if socket.send(Message::Text(f.to_string().into())).await.is_err() {
                        break;
                    }
                }
                // A slow page skips frames rather than holding the others back.
                Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => continue,
                Err(_) => break,
            },
            r = reply_rx.recv() => {
                let Some(r) = r else { break };
                if socket.send(Message::Text(r.into())).await.is_err() {
                    break;
                }
            }
            m = socket.recv() => {
                let Some(Ok(m)) = m else { break };
                let Message::Text(t) = m else { continue };
                let reply = handle_request(&app, t.as_str(), reply_tx.clone());
                if let Some(r) = reply {
                    if socket.send(Message::Text(r.into())).await.is_err() {
                        break;
                    }
                }
            }
        }
    }
}

/// A request from the page. Swaps run in their own task (the reply may take up to the
/// timeout) and answer through `reply`; a bad request is answered at once.
fn handle_request(app: &Arc<App>, text: &str, reply: tokio::sync::mpsc::Sender<String>) -> Option<String> {
    let req: Value = match serde_json::from_str(text) {
        Ok(v) => v,
        Err(e) => return Some(json!({ "type": "error", "text": format!("request is not JSON: {e}") }).to_string()),
    };
    match req.get("type").and_then(Value::as_str) {
        Some("swap") => {
            let Some(to) = req.get("to").and_then(Value::as_str).map(str::to_string) else {
                return Some(json!({ "type": "error", "text": "swap request without \"to\"" }).to_string());
            };
            let app = app.clone();
            tokio::spawn(async move {
                let t0 = Instant::now();
                let timeout = Duration::from_millis(SWAP_TIMEOUT_MS.load(std::sync::atomic::Ordering::Relaxed));
                let r = wrenchflow_bus::swap::request(&app.session, app.keys.robot(), &to, timeout).await;
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                let (ok, text) = match r {
                    Ok(t) => (true, t),
                    Err(t) => (false, t),
                };
                tracing::info!(to = %to, ok, "swap: {text}");
                let _ = reply.send(json!({ "type": "swap_reply", "to": to, "ok": ok, "text": text, "ms": ms }).to_string()).await;
            });
            None
        }
        other => Some(json!({ "type": "error", "text": format!("unknown request type {other:?}") }).to_string()),
    }
}

/// Edges of the latency histogram, µs.
pub fn hist_edges() -> Vec<f64> {
    (0..=HIST_BINS_PER_DECADE * HIST_DECADES).map(|i| HIST_LO_US * 10f64.powf(i as f64 / HIST_BINS_PER_DECADE as f64)).collect()
}

/// Counts per bin of `values`: bin 0 holds everything below the second edge, the last
/// bin everything at or above the last edge.
pub fn histogram(values: impl Iterator<Item = f64>, edges: &[f64]) -> Vec<u64> {
    let mut counts = vec![0u64; edges.len()];
    for v in values {
        let i = edges[1..].iter().position(|e| v < *e).unwrap_or(edges.len() - 1);
        counts[i] += 1;
    }
    counts
}

fn vec_or_null(v: Option<&[f64]>) -> Value {
    match v {
        Some(v) => Value::Array(v.iter().map(|x| finite_or_null(*x)).collect()),
        None => Value::Null,
    }
}

/// One frame: the latest state of everything the page shows.
pub fn frame(w: &Watch, frame_no: u64, t: f64) -> Value {
    let active = w.active.as_ref();
    let truth = w.truth_at_active();
    let truth_tau = w.truth.as_ref().filter(|t| t.has_tau_ext).map(|t| t.tau_ext.clone());
    let estimators: Vec<Value> = w
        .estimator_ids()
        .into_iter()
        .map(|id| {
            let e = w.estimators.get(&id);
            let force = e.and_then(|e| e.last.as_ref()).map(|s| {
                let f: Vec<f64> = s.wrench.iter().take(3).copied().collect();
                f.iter().map(|x| x * x).sum::<f64>().sqrt()
            });
            let (d50, d99, _) = e.map_or((0.0, 0.0, 0.0), |e| e.disagreement_window.stats());
            let status = w.status.get(&format!("estimator/{id}"));
            json!({
                "id": id,
                "algorithm": e.map_or("", |e| e.algorithm.as_str()),
                "active": e.is_some_and(|e| e.active),
                "warmed_up": e.is_some_and(|e| e.warmed_up),
                "alive": w.is_alive(&id),
                "force_norm": force.map_or(Value::Null, finite_or_null),
                "disagreement": e.and_then(|e| e.disagreement).map_or(Value::Null, finite_or_null),
                "disagreement_p50": finite_or_null(d50),
                "disagreement_p99": finite_or_null(d99),
                "seq": e.and_then(|e| e.last.as_ref()).and_then(|s| s.header.as_ref()).map(|h| h.seq),
                "samples_out": status.map(|s| s.samples_out),
                "step_cost_us": status.map(|s| finite_or_null(s.step_cost_mean_us)),
                "last_error": status.map(|s| s.last_error.clone()),
            })
        })
        .collect();
    let edges = hist_edges();
    let counts = histogram(w.end_to_end.values(), &edges);
    let stages: Vec<Value> = w
        .stage_latency
        .iter()
        .map(|(stage, win)| {
            let (p50, p99, max) = win.stats();
            let (s50, s99, _) = w.since_source.get(stage).map_or((0.0, 0.0, 0.0), |x| x.stats());
            json!({ "stage": stage, "p50_us": p50, "p99_us": p99, "max_us": max, "since_source_p50_us": s50, "since_source_p99_us": s99 })
        })
        .collect();
    let (e50, e99, emax) = w.end_to_end.stats();
    json!({
        "type": "frame",
        "frame": frame_no,
        "t": t,
        "robot": w.robot,
        "samples": w.samples,
        "seq": w.last_seq,
        "rate_hz": w.rate_hz,
        "missing": w.missing,
        "repeated": w.repeated,
        "active": w.active_id,
        "switches": w.switches.iter().rev().take(10).map(|(s, a, b)| json!({ "seq": s, "from": a, "to": b })).collect::<Vec<_>>(),
        "wrench": vec_or_null(active.map(|a| a.wrench.as_slice())),
        "truth": vec_or_null(truth.as_ref().map(|t| t.as_slice())),
        "tau_ext": vec_or_null(active.map(|a| a.tau_ext.as_slice())),
        "truth_tau_ext": vec_or_null(truth_tau.as_deref()),
        "safety": w.safety_json(),
        "estimators": estimators,
        "latency": {
            "edges_us": edges,
            "counts": counts,
            "end_to_end_p50_us": e50,
            "end_to_end_p99_us": e99,
            "end_to_end_max_us": emax,
            "stages": stages,
        },
        "alive": w.alive.iter().collect::<Vec<_>>(),
        "malformed": w.malformed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_bins_cover_every_value() {
        let edges = hist_edges();
        assert_eq!(edges.len(), 17);
        assert!((edges[4] - 100.0).abs() < 1e-9);
        let c = histogram([1.0, 15.0, 150.0, 1e9].into_iter(), &edges);
        assert_eq!(c.iter().sum::<u64>(), 4);
        assert_eq!(c[0], 2, "below the second edge");
        assert_eq!(c[edges.len() - 1], 1, "overflow");
    }
}
