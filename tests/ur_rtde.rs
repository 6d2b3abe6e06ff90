//! `wrenchflow ur-replay` speaks real RTDE (issue 17): SDU's `ur_rtde` client (PyPI
//! `ur_rtde` 1.6.x, its C++ client's Python bindings — third-party code written against
//! real controllers) connects with `RTDEReceiveInterface`, reads `getActualQ()`,
//! `getActualQd()`, `getActualCurrent()`, `getTargetQ()` and `getTimestamp()` equal to the
//! recording's rows, in order; its `DashboardClient.stop()` reaches the server, which says
//! so. Needs `ur_rtde` (scripts/setup.sh); fails with that message when it is missing.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;
use wrenchflow_integration::*;
use wrenchflow_offline::drive::csv_table::{family_names, CsvTable};

fn python_with_ur_rtde() -> String {
    wrenchflow_integration::monitoring::python_with("rtde_receive, dashboard_client", "ur_rtde", "ur_rtde==1.6.*")
}

struct Server {
    child: Child,
    lines: Arc<Mutex<Vec<String>>>,
}

impl Server {
    fn start(args: &[String]) -> Server {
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
        Server { child, lines }
    }

    fn wait_for(&self, what: &str, timeout: Duration) -> String {
        let t0 = Instant::now();
        loop {
            if let Some(l) = self.lines.lock().unwrap().iter().find(|l| l.contains(what)) {
                return l.clone();
            }
            assert!(t0.elapsed() < timeout, "ur-replay did not print {what:?} within {timeout:?}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A number the reader sent as its Python repr (parsed correctly rounded: bit for bit).
fn exact(v: &Value) -> f64 {
    v.as_str().and_then(|s| s.parse().ok()).unwrap_or_else(|| panic!("not a number string: {v}"))
}

/// The first row at or after `from` whose six values are exactly `v`.
fn row_of(block: &[f64], v: &[f64], from: usize) -> Option<usize> {
    (from..block.len() / 6).find(|r| block[r * 6..r * 6 + 6] == *v)
}

#[test]
fn ur_rtde_reads_the_recording_in_order_and_its_dashboard_stop_arrives() {
    let py = python_with_ur_rtde();
    let file = fixture("ur5_ntnu_no9_wdist_excerpt.csv");
    // ur_rtde's receive interface always connects to port 30004: a loopback address of
    // this process's own (all of 127/8 is loopback on Linux) keeps it apart.
    let pid = std::process::id();
    let host = format!("127.0.{}.{}", 100 + pid % 100, 2 + pid % 200);
    let dash = ports(1)[0].to_string();
    let server = Server::start(&args(&["ur-replay", file.to_str().unwrap(), "--host", &host, "--dashboard-port", &dash]));
    let banner = server.wait_for("RTDE on", Duration::from_secs(30));
    assert!(banner.contains("as a UR controller 3.15"), "a 125 Hz recording is served as a CB3: {banner}");

    let script = workspace_root().join("tests/python/ur_rtde_read.py");
    let out = Command::new(&py)
        .arg(&script)
        .args(["--host", &host, "--dashboard-port", &dash, "--count", "40"])
        .stdin(Stdio::null())
        .output()
        .expect("running ur_rtde_read.py");
    assert!(out.status.success(), "ur_rtde_read.py failed: {}", String::from_utf8_lossy(&out.stderr));
    let rows: Vec<Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON: {l}: {e}")))
        .collect();
    assert_eq!(rows.len(), 41, "40 readings and the dashboard's line");

    let table = CsvTable::read(&file).unwrap();
    let t = table.numeric_groups(&[&["t".to_string()]]).unwrap().remove(0);
    let blocks: Vec<(&str, Vec<f64>)> = [("actual_q", "q"), ("actual_qd", "qd"), ("actual_current", "i"), ("target_q", "q_target")]
        .iter()
        .map(|(var, prefix)| (*var, table.numeric_groups(&[&family_names(prefix, 6)]).unwrap().remove(0)))
        .collect();
    // Every value the client read is a row of the file, bit for bit, and the rows come in
    // order (each getter on its own: the client's receive thread may update between two).
    let mut first_q = None;
    let mut last_q = 0;
    for (var, block) in &blocks {
        let mut at = 0;
        for (k, r) in rows[..40].iter().enumerate() {
            let v: Vec<f64> = r[var].as_array().unwrap().iter().map(exact).collect();
            let Some(row) = row_of(block, &v, at) else {
                panic!("reading {k}: {var} = {v:?} is no row of the recording at or after row {at}")
            };
            at = row;
            if *var == "actual_q" {
                first_q.get_or_insert(row);
                last_q = row;
            }
        }
    }
    let (first, last) = (first_q.unwrap(), last_q);
    assert!(last >= first + 60, "the stream advances at the recording's rate: rows {first} → {last} in ~1 s of readings");
    let mut at = 0;
    for r in &rows[..40] {
        let ts = exact(&r["timestamp"]);
        at = (at..t.len()).find(|&k| t[k] - t[0] == ts).unwrap_or_else(|| panic!("timestamp {ts} is no row's t - t₀"));
    }

    assert_eq!(rows[40]["dashboard"], "stop sent");
    server.wait_for("ur-replay: dashboard \"stop\"", Duration::from_secs(5));
}
