//! MCAP recorder and reader: round trip, metadata, flushing, and files cut short by a
//! killed recorder.

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use prost::Message as _;
use wrenchflow_offline::msg::{self, MessageName};
use wrenchflow_offline::recording::{read_messages, read_messages_from_slice, Compression, Recorder, RecorderOptions, RecordingError};

fn tmp(name: &str) -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("recording-tests");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(format!("{}-{}-{name}", std::process::id(), N.fetch_add(1, Ordering::Relaxed)))
}

fn joint_state(seq: u64) -> msg::JointState {
    let x = seq as f64;
    msg::JointState {
        header: Some(msg::Header::source("ur5", seq, 1_000_000 + seq * 8_000_000, 0.008 * x)),
        q: (0..6).map(|j| 0.1 * j as f64 + 1e-3 * x).collect(),
        qd: vec![0.01 * x; 6],
        tau: vec![-0.5 * x; 6],
        current: vec![0.25; 6],
        torque_source: msg::TorqueSource::MotorCurrent as i32,
        ..Default::default()
    }
}

fn truth(seq: u64) -> msg::Truth {
    msg::Truth {
        header: Some(msg::Header::source("ur5", seq, 0, 0.008 * seq as f64)),
        wrench: vec![1.0, 2.0, 3.0, 0.1, 0.2, seq as f64],
        has_wrench: true,
        contact: matches!(seq % 3, 0),
        ..Default::default()
    }
}

fn opts(chunk: u64, compression: Compression) -> RecorderOptions {
    RecorderOptions { chunk_size_bytes: chunk, flush_interval: Duration::from_secs(3600), compression, sync_data: false }
}

/// Writes `n` joint states and truths, returning what was written in order.
fn write_samples(rec: &mut Recorder, n: u64) -> Vec<(String, String, u64, Vec<u8>)> {
    let mut written = Vec::new();
    for seq in 0..n {
        let js = joint_state(seq).encode_to_vec();
        rec.write("wf/ur5/joint_state", msg::JointState::NAME, 10 + seq, 20 + seq, &js).unwrap();
        written.push(("wf/ur5/joint_state".to_string(), msg::JointState::NAME.to_string(), 10 + seq, js));
        if seq % 2 == 0 {
            let tr = truth(seq);
            rec.write_message("wf/ur5/truth", 10 + seq, 20 + seq, &tr).unwrap();
            written.push(("wf/ur5/truth".to_string(), msg::Truth::NAME.to_string(), 10 + seq, tr.encode_to_vec()));
        }
    }
    written
}

#[test]
fn round_trip_every_compression() {
    for compression in [Compression::None, Compression::Lz4, Compression::Zstd] {
        let path = tmp("roundtrip.mcap");
        let mut rec = Recorder::create(&path, opts(4096, compression)).unwrap();
        let written = write_samples(&mut rec, 300);
        assert_eq!(rec.stats().messages_per_topic["wf/ur5/joint_state"], 300);
        assert_eq!(rec.stats().messages_per_topic["wf/ur5/truth"], 150);
        let stats = rec.finish().unwrap();
        assert_eq!(stats.messages, 450);
        assert!(stats.chunks > 1, "{compression:?}: small chunks expected, got {}", stats.chunks);

        let (messages, report) = read_messages(&path).unwrap();
        assert!(report.complete, "{compression:?}: {report:?}");
        assert!(!report.truncated);
        assert_eq!(report.ignored_bytes, 0);
        assert_eq!(report.chunks as u64, stats.chunks);
        assert_eq!(messages.len(), written.len());
        for (m, (topic, schema, log_time, payload)) in messages.iter().zip(&written) {
            assert_eq!(&m.topic, topic);
            assert_eq!(&m.schema_name, schema);
            assert_eq!(m.log_time_ns, *log_time);
            assert_eq!(m.publish_time_ns, log_time + 10);
            assert_eq!(&m.payload, payload);
        }
        // Sequence numbers count per channel.
        let seqs: Vec<u32> = messages.iter().filter(|m| m.topic == "wf/ur5/truth").map(|m| m.sequence).collect();
        assert_eq!(seqs, (0..150).collect::<Vec<u32>>());
        let decoded = msg::JointState::decode(messages[0].payload.as_slice()).unwrap();
        assert_eq!(decoded, joint_state(0));
    }
}

#[test]
fn schema_and_channel_metadata_read_by_the_mcap_crate() {
    let path = tmp("meta.mcap");
    let mut rec = Recorder::create(&path, opts(1 << 20, Compression::Zstd)).unwrap();
    write_samples(&mut rec, 20);
    rec.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();

    // The reference reader, which needs the footer and summary.
    let mut count = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert_eq!(m.channel.message_encoding, "protobuf");
        let schema = m.channel.schema.as_ref().expect("every channel has a schema");
        assert_eq!(schema.encoding, "protobuf");
        assert_eq!(&schema.data[..], msg::FILE_DESCRIPTOR_SET);
        match m.channel.topic.as_str() {
            "wf/ur5/joint_state" => assert_eq!(schema.name, "wrenchflow.v1.JointState"),
            "wf/ur5/truth" => assert_eq!(schema.name, "wrenchflow.v1.Truth"),
            other => panic!("unexpected topic {other}"),
        }
        count += 1;
    }
    assert_eq!(count, 30);
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a finished file has a summary");
    let stats = summary.stats.unwrap();
    assert_eq!(stats.message_count, 30);
    assert_eq!(stats.channel_count, 2);
    assert_eq!(stats.schema_count, 2);

    let (_, report) = read_messages(&path).unwrap();
    assert_eq!(report.channels.len(), 2);
    for c in &report.channels {
        assert_eq!(c.message_encoding, "protobuf");
        assert_eq!(c.schema_encoding, "protobuf");
        assert_eq!(c.schema_data_len, msg::FILE_DESCRIPTOR_SET.len());
    }
}

#[test]
fn truncated_at_any_offset_yields_the_complete_chunks() {
    let path = tmp("cut.mcap");
    let mut rec = Recorder::create(&path, opts(1500, Compression::Zstd)).unwrap();
    let written = write_samples(&mut rec, 120);
    rec.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();

    // Where each chunk ends and how many messages it holds, from the reference reader.
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let mut ends: Vec<(u64, usize)> = summary
        .chunk_indexes
        .iter()
        .map(|ci| {
            let n = summary.stream_chunk(&bytes, ci).unwrap().count();
            (ci.chunk_start_offset + ci.chunk_length, n)
        })
        .collect();
    ends.sort();
    assert!(ends.len() >= 5, "want several chunks, got {}", ends.len());
    let data_end = ends.last().unwrap().0 as usize;

    let expected_at = |len: usize| -> usize { ends.iter().filter(|(end, _)| *end as usize <= len).map(|(_, n)| n).sum() };
    // Every offset near the chunk boundaries and the start, and a stride through the rest.
    let mut offsets: Vec<usize> = (0..64).collect();
    for &(end, _) in &ends {
        let end = end as usize;
        offsets.extend(end.saturating_sub(24)..(end + 24).min(bytes.len()));
    }
    offsets.extend((0..bytes.len()).step_by(29));
    offsets.push(bytes.len());
    offsets.sort_unstable();
    offsets.dedup();

    for len in offsets {
        let prefix = &bytes[..len];
        match read_messages_from_slice("cut.mcap", prefix) {
            Err(RecordingError::NotMcap { .. }) => assert!(len < 8, "len {len}"),
            Err(e) => panic!("len {len}: {e}"),
            Ok((messages, report)) => {
                let want = expected_at(len);
                assert_eq!(messages.len(), want, "len {len}: {report:?}");
                for (m, w) in messages.iter().zip(&written) {
                    assert_eq!(m.payload, w.3, "len {len}");
                }
                if len < data_end {
                    assert!(report.truncated, "len {len}");
                    assert!(!report.complete);
                }
                assert_eq!(report.complete, len == bytes.len(), "len {len}");
                assert!(report.ignored_bytes <= len as u64);
            }
        }
    }
}

#[test]
fn a_killed_recorder_leaves_its_flushed_chunks_readable() {
    // What `kill -9` leaves is what the OS holds at that moment: copy the file while the
    // recorder is still open and has never been finished.
    let path = tmp("killed.mcap");
    let mut rec = Recorder::create(&path, opts(2000, Compression::Lz4)).unwrap();
    let copy_before_any = std::fs::read(&path).unwrap();
    write_samples(&mut rec, 100);
    rec.flush().unwrap();
    let flushed = rec.stats().messages as usize;
    write_samples(&mut rec, 3); // sits in the open chunk, never flushed
    let snapshot = std::fs::read(&path).unwrap();

    let (messages, report) = read_messages_from_slice("killed", &snapshot).unwrap();
    assert_eq!(messages.len(), flushed);
    assert!(report.truncated && !report.complete);
    assert_eq!(report.ignored_bytes, 0, "a flush leaves whole records: {report:?}");

    let (messages, report) = read_messages_from_slice("empty", &copy_before_any).unwrap();
    assert!(messages.is_empty());
    assert!(report.truncated);
    drop(rec); // dropping without finish still completes the file
    let (messages, report) = read_messages(&path).unwrap();
    assert!(report.complete);
    assert_eq!(messages.len(), flushed + 5);
}

/// Set in the child process of `kill_9_of_a_recording_process`.
const CHILD_ENV: &str = "WRENCHFLOW_RECORDER_CHILD";

#[test]
fn kill_9_of_a_recording_process() {
    if let Ok(dir) = std::env::var(CHILD_ENV) {
        // Child: record, flush, say how many messages are on disk, then keep an open chunk
        // and wait to be killed.
        let dir = PathBuf::from(dir);
        let mut rec = Recorder::create(dir.join("rec.mcap"), opts(3000, Compression::Zstd)).unwrap();
        write_samples(&mut rec, 200);
        rec.flush().unwrap();
        let flushed = rec.stats().messages;
        write_samples(&mut rec, 7);
        std::fs::write(dir.join("flushed.tmp"), flushed.to_string()).unwrap();
        std::fs::rename(dir.join("flushed.tmp"), dir.join("flushed")).unwrap();
        std::thread::sleep(Duration::from_secs(120));
        return;
    }
    let dir = tmp("kill9");
    std::fs::create_dir_all(&dir).unwrap();
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "kill_9_of_a_recording_process", "--nocapture"])
        .env(CHILD_ENV, &dir)
        .spawn()
        .unwrap();
    let marker = dir.join("flushed");
    let start = std::time::Instant::now();
    while !marker.exists() {
        if start.elapsed() > Duration::from_secs(60) || child.try_wait().unwrap().is_some() {
            let _ = child.kill();
            panic!("the recording child never reported");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    // Child::kill is SIGKILL on Unix: no destructor, no finish, no flush.
    child.kill().unwrap();
    child.wait().unwrap();
    let flushed: usize = std::fs::read_to_string(&marker).unwrap().parse().unwrap();
    let (messages, report) = read_messages(dir.join("rec.mcap")).unwrap();
    assert_eq!(messages.len(), flushed, "{report:?}");
    assert!(report.truncated && !report.complete);
}

#[test]
fn time_based_flushing_bounds_the_loss() {
    let path = tmp("timed.mcap");
    let interval = Duration::from_millis(20);
    let mut rec = Recorder::create(
        &path,
        RecorderOptions { chunk_size_bytes: u64::MAX, flush_interval: interval, compression: Compression::Zstd, sync_data: true },
    )
    .unwrap();
    let payload = joint_state(1).encode_to_vec();
    for i in 0..2000u64 {
        rec.write("wf/ur5/joint_state", msg::JointState::NAME, i, i, &payload).unwrap();
        if i % 100 == 0 {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    // 100 ms of writing with a 20 ms interval: several chunks, despite no size limit.
    assert!(rec.stats().chunks >= 2, "chunks {}", rec.stats().chunks);
    // Messages stop; a timer calling flush_if_due gets the rest to the disk.
    std::thread::sleep(interval + Duration::from_millis(5));
    assert!(rec.flush_if_due().unwrap());
    assert!(!rec.flush_if_due().unwrap(), "nothing left to flush");
    let snapshot = std::fs::read(&path).unwrap();
    let (messages, report) = read_messages_from_slice("timed", &snapshot).unwrap();
    assert_eq!(messages.len(), 2000);
    assert!(report.truncated);
    assert_eq!(report.chunks as u64, rec.stats().chunks);
    rec.finish().unwrap();
}

#[test]
fn bad_schema_names_and_topics_are_refused() {
    let path = tmp("bad.mcap");
    let mut rec = Recorder::create(&path, RecorderOptions::default()).unwrap();
    let e = rec.write("wf/ur5/joint_state", "JointState", 0, 0, b"").unwrap_err();
    assert!(e.to_string().contains("not a message of the wrenchflow schema"), "{e}");
    rec.write("wf/ur5/joint_state", msg::JointState::NAME, 0, 0, b"").unwrap();
    let e = rec.write("wf/ur5/joint_state", msg::Truth::NAME, 0, 0, b"").unwrap_err();
    assert!(e.to_string().contains("cannot also carry"), "{e}");
    rec.finish().unwrap();
}

#[test]
fn garbage_is_refused_or_cut_without_panic() {
    assert!(matches!(read_messages_from_slice("x", b""), Err(RecordingError::NotMcap { .. })));
    assert!(matches!(read_messages_from_slice("x", b"t,q_1\n0,1\n"), Err(RecordingError::NotMcap { .. })));
    let mut state = 0x2545_f491_4f6c_dd1du64;
    for round in 0..200 {
        let mut bytes = mcap::MAGIC.to_vec();
        for _ in 0..(round * 7) {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            bytes.push(state as u8);
        }
        // Whatever the bytes, an answer and no panic.
        let _ = read_messages_from_slice("garbage", &bytes);
    }
    // A real file with one flipped byte inside a chunk: still no panic.
    let path = tmp("flip.mcap");
    let mut rec = Recorder::create(&path, opts(1000, Compression::None)).unwrap();
    write_samples(&mut rec, 40);
    rec.finish().unwrap();
    let good = std::fs::read(&path).unwrap();
    for i in (8..good.len()).step_by(11) {
        let mut bad = good.clone();
        bad[i] ^= 0xff;
        let _ = read_messages_from_slice("flip", &bad);
    }
    assert!(matches!(read_messages(tmp("missing.mcap")), Err(RecordingError::Io { .. })));
}

/// Our files open in the Python reference reader, when it is installed (optional).
#[test]
fn python_mcap_reader_counts_our_messages() {
    let probe = std::process::Command::new("python3").args(["-c", "import mcap.reader"]).output();
    if !matches!(&probe, Ok(o) if o.status.success()) {
        eprintln!("note: python3 with the `mcap` package not available; skipping the Python reader check");
        return;
    }
    let path = tmp("python.mcap");
    let mut rec = Recorder::create(&path, opts(4096, Compression::Zstd)).unwrap();
    write_samples(&mut rec, 50);
    rec.finish().unwrap();
    let script = r#"
import sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    n = 0
    for schema, channel, message in r.iter_messages():
        assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
        assert schema.name in ("wrenchflow.v1.JointState", "wrenchflow.v1.Truth"), schema.name
        n += 1
decoded = 0
try:
    from mcap_protobuf.decoder import DecoderFactory
except ImportError:
    decoded = -1
if decoded == 0:
    # The descriptor set in the schema is enough to decode every message by name.
    with open(sys.argv[1], "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, m in r.iter_decoded_messages():
            assert m.header.robot == "ur5", m.header.robot
            decoded += 1
print(n, decoded)
"#;
    let out = std::process::Command::new("python3").args(["-c", script]).arg(&path).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let counts: Vec<&str> = stdout.split_whitespace().collect();
    assert_eq!(counts[0], "75", "{stdout}");
    if counts[1] == "-1" {
        eprintln!("note: `mcap-protobuf-support` not installed; decoding not checked");
    } else {
        assert_eq!(counts[1], "75", "{stdout}");
    }
}
