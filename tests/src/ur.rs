//! `wrenchflow ur-replay` as a child process: a recording served as a UR controller, and
//! what it printed of what its clients told it.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::bin;

pub struct UrReplay {
    child: Child,
    lines: Arc<Mutex<Vec<String>>>,
}

impl UrReplay {
    /// Starts `wrenchflow ARGS…` (`ur-replay FILE …`) and waits until it listens.
    pub fn start(args: &[String]) -> UrReplay {
        let mut child = Command::new(bin("wrenchflow"))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()
            .expect("spawning wrenchflow ur-replay");
        let lines = Arc::new(Mutex::new(Vec::new()));
        let out = child.stdout.take().unwrap();
        let l = lines.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                eprintln!("{line}");
                l.lock().unwrap().push(line);
            }
        });
        let s = UrReplay { child, lines };
        s.wait_for("RTDE on", Duration::from_secs(30));
        s
    }

    /// The first line containing `what`, waiting up to `timeout`.
    pub fn wait_for(&self, what: &str, timeout: Duration) -> String {
        let t0 = Instant::now();
        loop {
            if let Some(l) = self.lines().into_iter().find(|l| l.contains(what)) {
                return l;
            }
            assert!(t0.elapsed() < timeout, "ur-replay did not print {what:?} within {timeout:?}");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    pub fn lines(&self) -> Vec<String> {
        self.lines.lock().unwrap().clone()
    }

    /// The `t_ns=` of a line (the wall clock when the server read what it reports).
    pub fn t_ns(line: &str) -> Option<u64> {
        line.split_whitespace().find_map(|w| w.strip_prefix("t_ns="))?.parse().ok()
    }

    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for UrReplay {
    fn drop(&mut self) {
        self.kill();
    }
}
