//! `wrenchflow record` as a real process: no sample lost at 1 kHz over 60 s, and a
//! `kill -9` loses at most the last unflushed chunk.

use std::time::Duration;

use prost::Message;
use wrenchflow_core::msg::JointState;
use wrenchflow_integration::*;
use wrenchflow_offline::recording::read_messages;

/// (joint-state seqs, truth count, truncated, source stamp of the last joint state)
fn joint_state_seqs(path: &std::path::Path) -> (Vec<u64>, usize, bool, u64) {
    let (msgs, report) = read_messages(path).expect("recording readable");
    let mut seqs = Vec::new();
    let mut last_stamp = 0;
    let mut truths = 0;
    for m in &msgs {
        if m.topic == "wf/ur5/joint_state" {
            assert_eq!(m.schema_name, "wrenchflow.v1.JointState");
            let js = JointState::decode(&*m.payload).expect("decodes");
            let h = js.header.unwrap();
            seqs.push(h.seq);
            last_stamp = h.stamp_ns;
        } else if m.topic == "wf/ur5/truth" {
            truths += 1;
        }
    }
    (seqs, truths, report.truncated, last_stamp)
}

fn start_recorder(port: u16, hub: u16, out: &std::path::Path) -> Proc {
    start_recorder_with(port, hub, out, &[])
}

fn start_recorder_with(port: u16, hub: u16, out: &std::path::Path, extra: &[&str]) -> Proc {
    // Subcommand flags come after the subcommand.
    let mut v = vec!["record".to_string()];
    v.extend(node_args(port, Some(hub)).to_cli().unwrap());
    v.extend(args(&["--name", "ur5", "--flush-ms", "200", "-o", out.to_str().unwrap()]));
    v.extend(args(extra));
    Proc::spawn("wrenchflow", &v)
}

fn start_bridge(port: u16, hub: u16, seconds: u32) -> Proc {
    let mut a = node_args(port, Some(hub)).to_cli().unwrap();
    a.extend(args(&[
        "--robot",
        "ur5",
        "--sim",
        "free_motion",
        "--duration",
        &seconds.to_string(),
        "--no-safety-watchdog",
        "--wait-for",
        "wf/ur5/alive/recorder/*",
    ]));
    Proc::spawn("drive-bridge", &a)
}

/// A bridge's whole `seconds` at 1 kHz recorded to `out`, the recorder stopped cleanly.
fn record_whole_run(out: &std::path::Path, seconds: u32, extra: &[&str]) {
    let p = ports(2);
    let mut rec = start_recorder_with(p[0], p[1], out, extra);
    let mut bridge = start_bridge(p[1], p[0], seconds);
    let exit = bridge.wait_timeout(Duration::from_secs(30 + 2 * seconds as u64)).expect("bridge finished");
    assert!(exit.success());
    std::thread::sleep(Duration::from_millis(500));
    rec.signal("INT");
    let exit = rec.wait_timeout(Duration::from_secs(20)).expect("recorder finished");
    assert!(exit.success(), "recorder exit {exit:?}");
}

#[test]
fn no_sample_lost_at_1khz_over_60s() {
    let dir = std::env::temp_dir().join(format!("wf-rec-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("run.mcap");
    record_whole_run(&out, 60, &[]);

    let (seqs, truths, truncated, _) = joint_state_seqs(&out);
    assert!(!truncated, "a cleanly stopped recording has its footer");
    assert_eq!(seqs.len(), 60_000, "joint states recorded");
    assert!(seqs.iter().enumerate().all(|(i, s)| *s == i as u64 + 1), "contiguous sequence");
    assert_eq!(truths, 60_000);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_recording_split_by_size_is_whole_files_that_lose_nothing_between_them() {
    let dir = std::env::temp_dir().join(format!("wf-rec-split-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("split.mcap");
    record_whole_run(&out, 20, &["--split-mb", "2"]);

    assert!(!out.exists(), "a split recording is its parts only");
    let parts = wrenchflow::record::parts(&out);
    assert!(parts.len() >= 3, "20 s at 1 kHz in 2 MB parts: {} parts", parts.len());
    let mut all = Vec::new();
    for (k, part) in parts.iter().enumerate() {
        let (seqs, _, truncated, _) = joint_state_seqs(part);
        assert!(!truncated, "part {k} ({}) is a finished file", part.display());
        if k + 1 < parts.len() {
            // Split after the chunk that passed the size: at most a chunk (1 MiB) over.
            let size = std::fs::metadata(part).unwrap().len();
            assert!((2_000_000..2_000_000 + 1_200_000).contains(&size), "part {k}: {size} bytes");
        }
        all.extend(seqs);
    }
    assert_eq!(all.len(), 20_000, "joint states over all parts");
    assert!(all.iter().enumerate().all(|(i, s)| *s == i as u64 + 1), "contiguous across the parts");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn kill_9_loses_at_most_the_last_unflushed_chunk() {
    let dir = std::env::temp_dir().join(format!("wf-rec9-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("killed.mcap");
    let p = ports(2);
    let rec = start_recorder(p[0], p[1], &out);
    let mut bridge = start_bridge(p[1], p[0], 30);
    // Kill the recorder mid-stream, 4 s after the bridge starts publishing.
    std::thread::sleep(Duration::from_secs(6));
    let killed_at_ns = wrenchflow_core::time::now_ns();
    rec.signal("KILL");
    drop(rec);
    let bridge_alive_at_kill = bridge.child.try_wait().unwrap().is_none();
    assert!(bridge_alive_at_kill, "the bridge was still publishing when the recorder died");
    drop(bridge);

    let (seqs, _, truncated, last_stamp) = joint_state_seqs(&out);
    assert!(truncated, "a killed recorder leaves no footer");
    // What survives is a contiguous prefix from the first sample.
    assert!(!seqs.is_empty());
    assert!(seqs.iter().enumerate().all(|(i, s)| *s == i as u64 + 1), "contiguous prefix");
    // Everything published more than one flush interval (200 ms) before the kill was on
    // disk: the last surviving sample is younger than that, with 150 ms of slack for
    // delivery and scheduling on a loaded machine.
    let lost_ms = killed_at_ns.saturating_sub(last_stamp) as f64 / 1e6;
    assert!(lost_ms <= 350.0, "the last {lost_ms:.0} ms before the kill were lost");
    assert!(seqs.len() > 2_000, "only {} samples survived", seqs.len());
    let _ = std::fs::remove_dir_all(&dir);
}
