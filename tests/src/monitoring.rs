//! Helpers of the remote-monitoring tests: a simulated graph with two estimators kept up
//! for the length of a test, a minimal Chrome DevTools Protocol client for a headless
//! Debian chromium, and the Python interpreter with the example's packages.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use wrenchflow::graph::{Graph, Running};
use wrenchflow::up::estimator_spec;
use wrenchflow_bus::RobotArgs;
use wrenchflow_drive_bridge::BridgeArgs;

/// The two estimator instances of the monitoring graphs: the same observer at two gains,
/// so both warm up and the shadow's disagreement is small but not zero.
pub const EST_A: &str = "obs-a";
pub const EST_B: &str = "obs-b";

/// The simulated UR5 at 1 kHz (free motion) with two estimators, `EST_A` active, as six
/// real processes around the hub `base_port`; `wire` is the robot's name on the wire.
pub fn sim_graph_spec(wire: &str, base_port: u16, seconds: f64) -> Graph {
    let mut a = estimator_spec(&format!("momentum:{EST_A}")).unwrap();
    a.estimator.gain = vec![60.0];
    let mut b = estimator_spec(&format!("momentum:{EST_B}")).unwrap();
    b.estimator.gain = vec![25.0];
    let bridge = BridgeArgs { sim: Some("free_motion".into()), duration: Some(seconds), ..Default::default() };
    let mut g = Graph::new(RobotArgs { name: Some(wire.to_string()), ..RobotArgs::preset("ur5") }, bridge);
    g.estimators = vec![a, b];
    g.wrench_mapper.active = EST_A.into();
    g.base_port = base_port;
    g
}

/// Starts the graph; the caller keeps the hub session (`spec.hub_args()`) open, since
/// every child connects to it.
pub fn spawn_graph(spec: &Graph, hub: &zenoh::Session) -> Running {
    let _ = crate::bin("drive-bridge"); // builds the workspace's binaries once
    Running::start(spec, hub, &[], false, &[]).expect("starting the graph")
}

/// Waits until the active stream carries samples (the graph is up and past its start).
pub async fn wait_for_wrench(session: &zenoh::Session, wire: &str, timeout: Duration) {
    let sub = session.declare_subscriber(format!("wf/{wire}/wrench")).await.unwrap();
    tokio::time::timeout(timeout, sub.recv_async())
        .await
        .unwrap_or_else(|_| panic!("no sample on wf/{wire}/wrench within {timeout:?}"))
        .unwrap();
}

/// Whether the graph's wrench mapper answers swap queries: asks it to swap to an id
/// that runs nowhere, which a mapper with swap support refuses with an error reply; no
/// reply at all means a mapper without the queryable.
pub async fn mapper_answers_swaps(session: &zenoh::Session, wire: &str) -> bool {
    let replies = session
        .get(format!("wf/{wire}/config/active_estimator"))
        .payload("no-such-estimator-probe")
        .timeout(Duration::from_secs(2))
        .await
        .unwrap();
    replies.recv_async().await.is_ok()
}

/// A stand-in for the mapper's swap queryable, for a graph whose mapper has none: it
/// answers like the real one but changes nothing on the wrench stream.
pub async fn swap_responder(session: &zenoh::Session, wire: &str) -> tokio::task::JoinHandle<()> {
    let q = session.declare_queryable(format!("wf/{wire}/config/active_estimator")).await.unwrap();
    let key = format!("wf/{wire}/config/active_estimator");
    tokio::spawn(async move {
        let mut active = EST_A.to_string();
        while let Ok(query) = q.recv_async().await {
            let to = query.payload().and_then(|p| p.try_to_string().ok().map(|s| s.into_owned())).unwrap_or_default();
            if to == EST_A || to == EST_B {
                let text = if to == active { "already active".to_string() } else { format!("swapped {active} -> {to} at seq 0") };
                active = to;
                let _ = query.reply(key.clone(), text).await;
            } else {
                let _ = query.reply_err(format!("estimator {to:?} is not running")).await;
            }
        }
    })
}

// ---------------------------------------------------------------------------------------
// Headless chromium over the DevTools protocol.

/// Debian's chromium; the message says how to get it when it is missing.
pub fn chromium_path() -> PathBuf {
    if let Some(p) = std::env::var_os("CHROMIUM") {
        return PathBuf::from(p);
    }
    for p in ["/usr/bin/chromium", "/usr/bin/chromium-browser", "/usr/bin/google-chrome"] {
        if Path::new(p).exists() {
            return PathBuf::from(p);
        }
    }
    panic!("chromium not found (looked for /usr/bin/chromium, or set CHROMIUM): run scripts/setup.sh, which installs Debian's chromium");
}

/// A headless chromium with one page, driven over the DevTools protocol.
pub struct Browser {
    child: Child,
    _profile: PathBuf,
    ws: tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>,
    next_id: u64,
}

impl Browser {
    /// Starts chromium on `url` and attaches to its page. Flags: no sandbox (root in CI),
    /// no GPU, and no background networking (this machine's network is closed).
    pub async fn launch(url: &str) -> Browser {
        let mut b = Browser::launch_blank().await;
        b.navigate(url).await;
        b
    }

    /// Starts chromium on a blank page: its start-up burst (several processes on this
    /// 2-core machine) is then over before a graph runs beside it.
    pub async fn launch_blank() -> Browser {
        let url = "about:blank";
        let profile = std::env::temp_dir().join(format!("wf-chromium-{}-{}", std::process::id(), crate::ports(1)[0]));
        let _ = std::fs::remove_dir_all(&profile);
        std::fs::create_dir_all(&profile).unwrap();
        let mut child = Command::new(chromium_path())
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--no-default-browser-check",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--disable-extensions",
                "--window-size=1500,1350",
                "--remote-debugging-port=0",
                &format!("--user-data-dir={}", profile.display()),
                url,
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("starting chromium: {e} (scripts/setup.sh installs it)"));
        // Chromium prints the browser's DevTools endpoint on stderr once it listens.
        let stderr = child.stderr.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel::<String>();
        std::thread::spawn(move || {
            let mut sent = false;
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if !sent {
                    if let Some(rest) = line.split("DevTools listening on ").nth(1) {
                        let _ = tx.send(rest.trim().to_string());
                        sent = true;
                    }
                }
            }
        });
        let browser_ws = rx.recv_timeout(Duration::from_secs(30)).expect("chromium printed no DevTools endpoint within 30 s");
        let hostport = browser_ws.trim_start_matches("ws://").split('/').next().unwrap().to_string();
        let page_ws = page_target(&hostport, url);
        let (ws, _) = tokio_tungstenite::connect_async(page_ws.as_str()).await.expect("connecting to the page's DevTools socket");
        let mut b = Browser { child, _profile: profile, ws, next_id: 0 };
        b.call("Runtime.enable", json!({})).await;
        b
    }

    /// Loads `url` in the page and waits until it has loaded.
    pub async fn navigate(&mut self, url: &str) {
        let b = self;
        b.call("Page.navigate", json!({ "url": url })).await;
        // Evaluating before the navigation has committed would run on the previous
        // (blank) document: wait until the page itself has loaded.
        let want = url.to_string();
        b.wait_for("location.href + ' ' + document.readyState", Duration::from_secs(30), |v| {
            v.as_str() == Some(&format!("{want} complete"))
        })
        .await;
    }

    /// Sends one command and waits for its result (events in between are skipped).
    pub async fn call(&mut self, method: &str, params: Value) -> Value {
        self.try_call(method, params).await.unwrap_or_else(|e| panic!("DevTools {method}: {e}"))
    }

    /// As `call`, a protocol error (e.g. "execution context destroyed" mid-navigation)
    /// returned instead of panicking.
    pub async fn try_call(&mut self, method: &str, params: Value) -> Result<Value, String> {
        self.next_id += 1;
        let id = self.next_id;
        let msg = json!({ "id": id, "method": method, "params": params }).to_string();
        self.ws.send(tokio_tungstenite::tungstenite::Message::Text(msg.into())).await.expect("DevTools send");
        loop {
            let m = tokio::time::timeout(Duration::from_secs(20), self.ws.next())
                .await
                .unwrap_or_else(|_| panic!("no DevTools reply to {method} within 20 s"))
                .expect("DevTools socket closed")
                .expect("DevTools socket error");
            let tokio_tungstenite::tungstenite::Message::Text(t) = m else { continue };
            let v: Value = serde_json::from_str(t.as_str()).expect("DevTools JSON");
            if v.get("id").and_then(Value::as_u64) == Some(id) {
                if let Some(e) = v.get("error") {
                    return Err(e.to_string());
                }
                return Ok(v["result"].clone());
            }
        }
    }

    /// Evaluates a JavaScript expression in the page and returns its value.
    pub async fn eval(&mut self, expr: &str) -> Value {
        self.try_eval(expr).await.unwrap_or_else(|e| panic!("{e}"))
    }

    /// As `eval`, a thrown exception or a protocol error returned as the error.
    pub async fn try_eval(&mut self, expr: &str) -> Result<Value, String> {
        let r = self
            .try_call("Runtime.evaluate", json!({ "expression": expr, "returnByValue": true }))
            .await
            .map_err(|e| format!("DevTools Runtime.evaluate of {expr:?}: {e}"))?;
        if let Some(e) = r.get("exceptionDetails") {
            let what = e["exception"]["description"].as_str().map(str::to_string).unwrap_or_else(|| e.to_string());
            return Err(format!("page threw on {expr:?}: {what}"));
        }
        Ok(r["result"].get("value").cloned().unwrap_or(Value::Null))
    }

    /// Polls `expr` until `pred` holds on its value; an expression that throws (the page
    /// not built yet) is polled again, and its last error is reported on timeout.
    pub async fn wait_for(&mut self, expr: &str, timeout: Duration, pred: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + timeout;
        loop {
            let v = self.try_eval(expr).await;
            if let Ok(v) = &v {
                if pred(v) {
                    return v.clone();
                }
            }
            if Instant::now() > deadline {
                match v {
                    Ok(v) => panic!("page: {expr} = {v} did not reach the expected value within {timeout:?}"),
                    Err(e) => panic!("page: {e}, still after {timeout:?}"),
                }
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// A PNG screenshot of the page.
    pub async fn screenshot(&mut self, path: &Path) {
        use base64::Engine;
        let r = self.call("Page.captureScreenshot", json!({ "format": "png" })).await;
        let png = base64::engine::general_purpose::STANDARD.decode(r["data"].as_str().expect("screenshot data")).expect("base64");
        std::fs::write(path, png).unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self._profile);
    }
}

/// The DevTools socket of the page showing `url`, from the browser's /json/list.
fn page_target(hostport: &str, url: &str) -> String {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Ok(body) = http_get(hostport, "/json/list") {
            if let Ok(Value::Array(targets)) = serde_json::from_str::<Value>(&body) {
                for t in targets {
                    // The one page chromium opened (its url may still be about:blank
                    // while loading; `launch` navigates it to `url` anyway).
                    if t["type"] == "page" {
                        if let Some(ws) = t["webSocketDebuggerUrl"].as_str() {
                            return ws.to_string();
                        }
                    }
                }
            }
        }
        assert!(Instant::now() < deadline, "chromium opened no page on {url}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// A plain HTTP/1.1 GET on loopback (enough for DevTools' JSON and the dashboard).
pub fn http_get(hostport: &str, path: &str) -> std::io::Result<String> {
    let mut s = std::net::TcpStream::connect(hostport)?;
    s.set_read_timeout(Some(Duration::from_secs(5)))?;
    write!(s, "GET {path} HTTP/1.1\r\nHost: {hostport}\r\nConnection: close\r\n\r\n")?;
    // Chromium's DevTools server keeps the connection open despite `Connection: close`,
    // so read by Content-Length instead of to end of stream.
    let mut raw = Vec::new();
    let mut chunk = [0u8; 8192];
    loop {
        if let Some(end) = find_header_end(&raw) {
            let head = String::from_utf8_lossy(&raw[..end]).to_ascii_lowercase();
            let len = head.lines().find_map(|l| l.strip_prefix("content-length:").map(|v| v.trim().parse::<usize>().unwrap_or(0)));
            if let Some(len) = len {
                if raw.len() >= end + 4 + len {
                    return Ok(String::from_utf8_lossy(&raw[end + 4..end + 4 + len]).into_owned());
                }
            }
        }
        match s.read(&mut chunk) {
            Ok(0) => break,
            Ok(k) => raw.extend_from_slice(&chunk[..k]),
            Err(e) => return Err(e),
        }
    }
    let text = String::from_utf8_lossy(&raw).into_owned();
    Ok(text.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default())
}

fn find_header_end(raw: &[u8]) -> Option<usize> {
    raw.windows(4).position(|w| w == b"\r\n\r\n")
}

// ---------------------------------------------------------------------------------------
// Python.

/// The Python interpreter for the example (`WRENCHFLOW_PYTHON`, else `python3`), checked
/// to have the Zenoh client and grpcio-tools; the panic says how to install them.
pub fn python_with_packages() -> String {
    python_with("zenoh, grpc_tools, google.protobuf", "the example's packages", "eclipse-zenoh==1.10.*' protobuf 'grpcio-tools")
}

/// The Python interpreter (`WRENCHFLOW_PYTHON`, else `python3`), checked to import
/// `modules`; the panic names `what` is missing and the pip line (`pip`) setup.sh runs.
pub fn python_with(modules: &str, what: &str, pip: &str) -> String {
    let py = std::env::var("WRENCHFLOW_PYTHON").unwrap_or_else(|_| "python3".to_string());
    let out = Command::new(&py)
        .args(["-c", &format!("import {modules}")])
        .output()
        .unwrap_or_else(|e| panic!("{py} not runnable ({e}): install Python 3 or set WRENCHFLOW_PYTHON"));
    assert!(
        out.status.success(),
        "{py} lacks {what} — run scripts/setup.sh (pip install '{pip}'): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    py
}
