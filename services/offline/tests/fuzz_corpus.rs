//! The bounded fuzz run of `cargo test` for the offline readers (fuzz/README.md): every
//! committed corpus file of every target of this crate, then a fixed number of seeded
//! mutations of them, through the entries the cargo-fuzz targets call
//! (`wrenchflow_offline::fuzz`). Fails on a panic, a refusal without a message, a case
//! slower than `MAX_CASE_S`, and aborts naming the case on an allocation above
//! `MAX_ALLOCATION` (see `wrenchflow_core::fuzz`).

use std::path::PathBuf;
use std::time::Instant;

use wrenchflow_core::fuzz::{replay as replay_target, CappedAlloc};
use wrenchflow_offline::fuzz;

#[global_allocator]
static ALLOC: CappedAlloc = CappedAlloc;

fn corpus_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus")
}

/// Mutated cases per target: a few seconds each in a debug build. `WRENCHFLOW_FUZZ_CASES`
/// sets another count for a longer local run.
fn cases() -> usize {
    std::env::var("WRENCHFLOW_FUZZ_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(2000)
}

fn replay(name: &str) {
    let entry = fuzz::TARGETS.iter().find(|(n, _)| *n == name).expect("a target of this crate").1;
    let failures = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("fuzz-failures");
    let t0 = Instant::now();
    let s = replay_target(name, entry, &corpus_root().join(name), cases(), &failures).unwrap_or_else(|e| panic!("{e}"));
    eprintln!(
        "{name}: {} corpus files + {} mutations ({} refused), slowest case {:.3} s, {:.1} s in all",
        s.corpus_files,
        s.mutated_cases,
        s.refused,
        s.slowest_s,
        t0.elapsed().as_secs_f64()
    );
}

macro_rules! targets {
    ($($t:ident),* $(,)?) => {
        $(#[test] fn $t() { replay(stringify!($t)) })*

        #[test]
        fn every_target_is_replayed() {
            let names: Vec<&str> = fuzz::TARGETS.iter().map(|(n, _)| *n).collect();
            assert_eq!(names, [$(stringify!($t)),*]);
        }
    };
}

targets!(scenario, replay_csv, model_csv, eval, mcap);

/// Writes the generated seeds (small MCAP recordings by the project's recorder, a model
/// CSV, an eval input) into the corpus:
/// `cargo test -p wrenchflow-offline --test fuzz_corpus -- --ignored write_seeds`.
#[test]
#[ignore = "writes the generated seeds into fuzz/corpus"]
fn write_seeds() {
    use wrenchflow_offline::msg;
    use wrenchflow_offline::recording::{Compression, Recorder, RecorderOptions};

    let write = |target: &str, file: &str, bytes: &[u8]| {
        let dir = corpus_root().join(target);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(file), bytes).unwrap();
    };
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("fuzz-seeds");
    std::fs::create_dir_all(&tmp).unwrap();
    let n = 6;
    let joint_state = |k: u64| msg::JointState {
        header: Some(msg::Header::source("ur5", k, k * 1_000_000, k as f64 * 1e-3)),
        q: (0..n).map(|i| 0.1 * i as f64).collect(),
        qd: vec![0.5; n],
        tau: vec![1.0; n],
        ..Default::default()
    };
    // The recorder's own files embed the schema's descriptor set (tens of kB a channel).
    for (name, compression) in [("zstd.mcap", Compression::Zstd)] {
        let path = tmp.join(name);
        // Small chunks: a few in a file of a few messages.
        let opts = RecorderOptions { chunk_size_bytes: 4096, compression, ..Default::default() };
        let mut rec = Recorder::create(&path, opts).unwrap();
        for k in 1..=4u64 {
            let js = joint_state(k);
            rec.write_message("wf/ur5/joint_state", k * 1_000_000, k * 1_000_000, &js).unwrap();
            let truth = msg::Truth {
                header: js.header.clone(),
                wrench: vec![0.0, 0.0, -5.0, 0.0, 0.0, 0.0],
                has_wrench: true,
                contact: k > 2,
                ..Default::default()
            };
            rec.write_message("wf/ur5/truth", k * 1_000_000, k * 1_000_000, &truth).unwrap();
        }
        rec.finish().unwrap();
        write("mcap", name, &std::fs::read(&path).unwrap());
    }
    // Small ones without schema data, so mutations reach the chunks and messages.
    use prost::Message as _;
    for (name, compression) in [("small.mcap", None), ("small_zstd.mcap", Some(mcap::Compression::Zstd))] {
        let opts = mcap::WriteOptions::new().compression(compression).chunk_size(Some(400));
        let mut w = opts.create(std::io::Cursor::new(Vec::new())).unwrap();
        let schema = w.add_schema("wrenchflow.v1.JointState", "protobuf", b"").unwrap();
        let channel = w.add_channel(schema, "wf/ur5/joint_state", "protobuf", &Default::default()).unwrap();
        for k in 1..=4u64 {
            let header = mcap::records::MessageHeader { channel_id: channel, sequence: k as u32, log_time: k, publish_time: k };
            w.write_to_known_channel(&header, &joint_state(k).encode_to_vec()).unwrap();
        }
        w.finish().unwrap();
        write("mcap", name, &w.into_inner().into_inner());
    }

    let cols: Vec<String> = ["q", "qd", "qdd"].iter().flat_map(|f| (1..=n).map(move |i| format!("{f}_{i}"))).collect();
    let rows: Vec<String> = (0..3).map(|k| (0..3 * n).map(|c| format!("{}", 0.1 * (k + c) as f64)).collect::<Vec<_>>().join(",")).collect();
    write("model_csv", "ur5.csv", format!("{}\n{}\n", cols.join(","), rows.join("\n")).as_bytes());
}

fn corpus_file(target: &str, file: &str) -> Vec<u8> {
    std::fs::read(corpus_root().join(target).join(file)).unwrap()
}

/// What the fuzzers found (kept in the corpus as `crash-*`) is refused with an error that
/// names the field, not a hang.
#[test]
fn found_inputs_are_refused_with_a_message() {
    let e = fuzz::scenario(&corpus_file("scenario", "crash-preroll-hang.toml")).unwrap_err();
    assert!(e.contains("preroll_s = 100000 is 400000000 physics substeps"), "{e}");
    let e = fuzz::scenario(&corpus_file("scenario", "crash-substeps-hang.toml")).unwrap_err();
    assert!(e.contains("substep_s = 0.000000001 gives 1000000 substeps per period_s = 0.001: at most 1000"), "{e}");
}

/// MCAP records whose length fields claim more than the file holds (a chunk, a record in a
/// chunk, a string) stop the read there, with the reason, instead of allocating the claim
/// (the last two were found by the fuzzers: 3 GB asked for a header's string).
#[test]
fn mcap_length_fields_are_bounded_by_the_file() {
    for (file, reason) in [
        ("crash-chunk-size-huge-plain.mcap", "uncompressed, it declares 8444080487630110747 bytes and holds"),
        ("crash-chunk-size-huge-zstd.mcap", "it declares 8444080487630110747 bytes uncompressed, at most"),
        ("crash-inner-record-huge.mcap", "chunk at byte 41 is unreadable"),
        // A header record's string claiming GBs: the header is skipped, the read stops later.
        ("crash-string-length-huge.mcap", "cut short"),
        ("crash-oom-string-length.mcap", ""),
    ] {
        let (_, report) = wrenchflow_offline::recording::read_messages_from_slice(file, &corpus_file("mcap", file)).unwrap();
        let why = report.stopped_because.unwrap_or_default();
        assert!(why.contains(reason), "{file}: {why}");
    }
}
