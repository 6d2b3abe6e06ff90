//! `wrenchflow up` as a child process, and what tests watch it with.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use prost::Message;

use crate::bin;
use crate::faults::strip_ansi;

pub type Lines = Arc<Mutex<Vec<String>>>;

/// `wrenchflow up` as a process, its stdout and stderr (its stages' logs) collected.
pub struct Up {
    pub child: Child,
    pub out: Lines,
    pub err: Lines,
}

pub fn collect(r: impl std::io::Read + Send + 'static) -> Lines {
    let lines: Lines = Arc::default();
    let l = lines.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(r).lines().map_while(Result::ok) {
            l.lock().unwrap().push(strip_ansi(&line));
        }
    });
    lines
}

impl Up {
    pub fn start(flags: &[&str]) -> Up {
        let _ = bin("drive-bridge"); // the stage binaries beside `wrenchflow`
        let mut child = Command::new(bin("wrenchflow"))
            .arg("up")
            .args(flags)
            .env("RUST_LOG", "info,zenoh=warn")
            .env_remove("RUST_BACKTRACE")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("wrenchflow up");
        let out = collect(child.stdout.take().unwrap());
        let err = collect(child.stderr.take().unwrap());
        Up { child, out, err }
    }

    /// The pid `up` printed for a stage instance (`estimator/a`).
    pub fn pid(&self, instance: &str) -> u32 {
        let t0 = Instant::now();
        loop {
            let found = self.out.lock().unwrap().iter().find_map(|l| {
                let mut w = l.split_whitespace();
                (w.next() == Some(instance) && w.next() == Some("pid")).then(|| w.next().and_then(|p| p.parse().ok())).flatten()
            });
            if let Some(p) = found {
                return p;
            }
            assert!(t0.elapsed() < Duration::from_secs(30), "no pid printed for {instance}: {:?}", self.out.lock().unwrap());
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    pub fn stop(&mut self) -> std::process::ExitStatus {
        let _ = Command::new("kill").args(["-TERM", &self.child.id().to_string()]).status();
        let t0 = Instant::now();
        loop {
            if let Ok(Some(s)) = self.child.try_wait() {
                // The reader threads see EOF: give them a moment to take the last lines.
                std::thread::sleep(Duration::from_millis(200));
                return s;
            }
            assert!(t0.elapsed() < Duration::from_secs(20), "`up` did not exit on SIGTERM");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Our stages' ERROR lines. Zenoh's own "Received Data for unknown expr_id" when a
    /// session closes with samples in flight is its noise, not ours (see the note).
    pub fn errors(&self) -> Vec<String> {
        self.err.lock().unwrap().iter().filter(|l| l.contains(" ERROR ") && !l.contains("unknown expr_id")).cloned().collect()
    }
}

impl Drop for Up {
    fn drop(&mut self) {
        if self.running() {
            self.stop();
        }
    }
}

pub fn signal(pid: u32, sig: &str) {
    let ok = Command::new("kill").args([&format!("-{sig}"), &pid.to_string()]).status().unwrap().success();
    assert!(ok, "kill -{sig} {pid}");
}

/// Every sample on `key`, decoded, as it arrives.
pub async fn log<M: Message + Default + Send + 'static>(
    s: &zenoh::Session,
    key: &str,
) -> (Arc<Mutex<Vec<M>>>, zenoh::pubsub::Subscriber<()>) {
    let v: Arc<Mutex<Vec<M>>> = Arc::default();
    let w = v.clone();
    let sub = s
        .declare_subscriber(key.to_string())
        .callback(move |x| {
            if let Ok(m) = M::decode(&*x.payload().to_bytes()) {
                w.lock().unwrap().push(m);
            }
        })
        .await
        .unwrap();
    (v, sub)
}

pub async fn wait_until(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < timeout, "timed out after {timeout:?} waiting for {what}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}
