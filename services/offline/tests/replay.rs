//! Replay of CSV recordings (the shared data's column format) and of our own MCAP files.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use wrenchflow_offline::drive::{DriveError, DriveSample, DriveSource, ReplayOptions, ReplaySource, TruthSample};
use wrenchflow_offline::msg::{self, TorqueSource};
use wrenchflow_offline::recording::{Compression, Recorder, RecorderOptions};

const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/replay");
/// Current → torque gains used for the UR5 excerpt (any finite values do for replay).
const UR5_GAINS: [f64; 6] = [13.0, 13.0, 10.0, 7.5, 7.0, 7.0];

fn fixture(name: &str) -> PathBuf {
    Path::new(FIXTURES).join(name)
}

fn tmp(name: &str) -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("replay-tests");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(format!("{}-{}-{name}", std::process::id(), N.fetch_add(1, Ordering::Relaxed)))
}

fn write_tmp(name: &str, contents: &[u8]) -> PathBuf {
    let p = tmp(name);
    std::fs::write(&p, contents).unwrap();
    p
}

/// A deliberately naive reader of the fixture, to check the replay against.
struct Plain {
    header: Vec<String>,
    rows: Vec<Vec<f64>>,
}
impl Plain {
    fn read(path: &Path) -> Plain {
        let text = std::fs::read_to_string(path).unwrap();
        let mut lines = text.lines();
        let header = lines.next().unwrap().split(',').map(str::to_string).collect();
        let rows = lines.map(|l| l.split(',').map(|c| c.parse().unwrap()).collect()).collect();
        Plain { header, rows }
    }
    fn get(&self, row: usize, col: &str) -> f64 {
        let c = self.header.iter().position(|h| h == col).unwrap_or_else(|| panic!("no {col}"));
        self.rows[row][c]
    }
    fn family(&self, row: usize, prefix: &str, n: usize) -> Vec<f64> {
        (1..=n).map(|j| self.get(row, &format!("{prefix}_{j}"))).collect()
    }
}

fn drain(src: &mut ReplaySource) -> Vec<DriveSample> {
    let mut out = DriveSample::default();
    let mut v = Vec::new();
    while src.next_sample(&mut out).unwrap() {
        v.push(out.clone());
    }
    v
}

fn input_error(r: Result<ReplaySource, DriveError>) -> String {
    match r {
        Err(DriveError::Input(m)) => m,
        Err(other) => panic!("expected an input error, got {other:?}"),
        Ok(_) => panic!("expected an input error, the file opened"),
    }
}

fn gains() -> ReplayOptions {
    ReplayOptions { drive_gains: Some(UR5_GAINS.to_vec()), expected_joints: Some(6), ..Default::default() }
}

#[test]
fn ur5_excerpt_replays_motor_currents_times_gains() {
    let path = fixture("ur5_standstill_ft_excerpt.csv");
    let plain = Plain::read(&path);
    let mut src = ReplaySource::open(&path, gains()).unwrap();
    assert_eq!(src.kind(), "replay");
    assert_eq!(src.n_joints(), 6);
    assert_eq!(src.len(), 200);
    assert!(!src.has_truth(), "the real UR5 has no ground truth columns");
    assert!((src.period() - 0.008).abs() < 1e-12, "period {}", src.period());
    assert_eq!(src.torque_source(), TorqueSource::MotorCurrent);

    let samples = drain(&mut src);
    assert_eq!(samples.len(), 200);
    for (k, s) in samples.iter().enumerate() {
        assert_eq!(s.t, plain.get(k, "t"));
        assert_eq!(src.times()[k], s.t);
        assert_eq!(s.q, plain.family(k, "q", 6));
        assert_eq!(s.qd, plain.family(k, "qd", 6));
        let i = plain.family(k, "i", 6);
        assert_eq!(s.current, i);
        let tau: Vec<f64> = i.iter().zip(UR5_GAINS).map(|(i, g)| i * g).collect();
        assert_eq!(s.tau, tau);
        assert_eq!(s.q_cmd, plain.family(k, "q_target", 6));
        assert_eq!(s.qd_cmd, plain.family(k, "qd_target", 6));
        assert_eq!(s.torque_source, TorqueSource::MotorCurrent);
        assert_eq!(s.truth, None);
        if k > 0 {
            assert!(s.t > samples[k - 1].t);
        }
    }
    // A known cell: row 1 (line 2), i_2 = 1.97055 A.
    assert_eq!(samples[0].current[1], 1.97055);
    assert_eq!(samples[0].tau[1], 1.97055 * UR5_GAINS[1]);

    let mut out = DriveSample::default();
    assert!(!src.next_sample(&mut out).unwrap(), "finite source ends");
    assert!(!src.next_sample(&mut out).unwrap());
}

/// With a torque lag the kinematic columns are delayed to the torque's instant, from past
/// rows only; the torque, the current and the time stamps stay as recorded.
#[test]
fn torque_lag_delays_positions_and_velocities_not_the_torque() {
    let path = fixture("ur5_standstill_ft_excerpt.csv");
    let plain = Plain::read(&path);
    let lag = 0.006; // 3/4 of the excerpt's 8 ms period
    let mut src = ReplaySource::open(&path, ReplayOptions { torque_lag_s: lag, ..gains() }).unwrap();
    let samples = drain(&mut src);
    assert_eq!(samples.len(), 200);
    for (k, s) in samples.iter().enumerate() {
        assert_eq!(s.t, plain.get(k, "t"));
        assert_eq!(s.current, plain.family(k, "i", 6));
        if k == 0 {
            assert_eq!(s.q, plain.family(0, "q", 6), "nothing before the first row: held");
            continue;
        }
        let a = (s.t - lag - plain.get(k - 1, "t")) / (plain.get(k, "t") - plain.get(k - 1, "t"));
        assert!((0.0..1.0).contains(&a), "row {k}: the lag is within one period here ({a})");
        for (prefix, got) in [("q", &s.q), ("qd", &s.qd), ("q_target", &s.q_cmd), ("qd_target", &s.qd_cmd)] {
            let (x0, x1) = (plain.family(k - 1, prefix, 6), plain.family(k, prefix, 6));
            for j in 0..6 {
                let want = x0[j] + a * (x1[j] - x0[j]);
                assert!((got[j] - want).abs() <= 1e-12 * (1.0 + want.abs()), "row {k} {prefix}_{}: {} vs {want}", j + 1, got[j]);
            }
        }
    }
    let bad = ReplaySource::open(&path, ReplayOptions { torque_lag_s: -0.001, ..gains() });
    assert!(input_error(bad).contains("torque_lag_s"));
}

#[test]
fn panda_excerpt_replays_joint_torque_and_truth() {
    let path = fixture("panda_collision_pulse_excerpt.csv");
    let plain = Plain::read(&path);
    let mut src = ReplaySource::open_csv(&path, ReplayOptions { expected_joints: Some(7), ..Default::default() }).unwrap();
    assert_eq!(src.n_joints(), 7);
    assert_eq!(src.len(), 250);
    assert!(src.has_truth());
    assert!((src.period() - 0.001).abs() < 1e-9);
    let samples = drain(&mut src);
    let mut contacts = 0;
    for (k, s) in samples.iter().enumerate() {
        assert_eq!(s.t, plain.get(k, "t"));
        assert_eq!(s.q, plain.family(k, "q", 7));
        assert_eq!(s.tau, plain.family(k, "tau", 7));
        assert_eq!(s.torque_source, TorqueSource::JointTorque);
        assert!(s.current.is_empty(), "no motor currents in the simulation");
        assert_eq!(s.q_cmd, plain.family(k, "q_target", 7));
        let truth = s.truth.as_ref().expect("truth on every row");
        let w: Vec<f64> = ["fext_fx", "fext_fy", "fext_fz", "fext_mx", "fext_my", "fext_mz"].iter().map(|c| plain.get(k, c)).collect();
        assert_eq!(truth.wrench.unwrap().to_vec(), w);
        assert_eq!(truth.tau_ext.as_ref().unwrap(), &plain.family(k, "tau_ext", 7));
        assert_eq!(truth.contact, plain.get(k, "contact") != 0.0);
        contacts += truth.contact as usize;
    }
    // The first pulse: contact from t = 1.655 to 1.756 s inclusive, 40-80 N.
    assert_eq!(contacts, 102);
    let during = samples.iter().find(|s| (s.t - 1.7).abs() < 1e-9).unwrap();
    let f = during.truth.as_ref().unwrap().wrench.unwrap();
    let norm = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
    assert!((40.0..=80.0).contains(&norm), "|F| = {norm}");
}

#[test]
fn rewind_starts_again() {
    let mut src = ReplaySource::open(fixture("panda_collision_pulse_excerpt.csv"), ReplayOptions::default()).unwrap();
    let first = drain(&mut src);
    assert_eq!(src.position(), 250);
    src.rewind().unwrap();
    assert_eq!(src.position(), 0);
    let second = drain(&mut src);
    assert_eq!(first, second);
    // Commands and holds do not disturb a replay.
    src.rewind().unwrap();
    src.command(&[0.0; 7], &[0.0; 7]).unwrap();
    src.set_hold(true);
    assert!(src.holding());
    let mut out = DriveSample::default();
    assert!(src.next_sample(&mut out).unwrap());
    assert_eq!(out, first[0]);
}

#[test]
fn columns_in_any_order_extras_ignored_missing_qd_differenced() {
    let csv = b"label,q_2,t,note,q_1,contact\nfoo,0.0,10.0,x,1.0,0\nbar,0.5,10.5,y,1.0,1\nbaz,0.5,11.5,z,0.0,0\n";
    let path = write_tmp("order.csv", csv);
    let mut src = ReplaySource::open(&path, ReplayOptions::default()).unwrap();
    assert_eq!(src.n_joints(), 2);
    assert!(src.has_truth(), "contact alone is truth");
    assert!((src.period() - 0.75).abs() < 1e-12, "median of 0.5 and 1.0");
    let s = drain(&mut src);
    assert_eq!(s[0].q, vec![1.0, 0.0]);
    assert_eq!(s[0].qd, vec![0.0, 0.0], "first row: no previous sample");
    assert_eq!(s[1].qd, vec![0.0, 1.0]);
    assert_eq!(s[2].qd, vec![-1.0, 0.0]);
    assert_eq!(s[1].torque_source, TorqueSource::None);
    assert_eq!(s[1].tau, vec![0.0, 0.0]);
    assert!(s[1].current.is_empty() && s[1].q_cmd.is_empty() && s[1].qd_cmd.is_empty());
    assert_eq!(s[1].truth, Some(TruthSample { wrench: None, tau_ext: None, contact: true }));
    assert!(!s[2].truth.as_ref().unwrap().contact);
}

#[test]
fn bom_crlf_and_spaces_are_tolerated() {
    let csv = "\u{feff}t, q_1 ,q_2\r\n0, 1.5 ,2\r\n0.1,1.5,2\r\n\r\n";
    let s = drain(&mut ReplaySource::from_csv_bytes("bom.csv", csv.as_bytes(), ReplayOptions::default()).unwrap());
    assert_eq!(s.len(), 2);
    assert_eq!(s[0].q, vec![1.5, 2.0]);
}

#[test]
fn tau_is_preferred_over_currents_and_currents_still_reported() {
    let csv = b"t,q_1,tau_1,i_1\n0,0,5,2\n0.1,0,6,3\n";
    let path = write_tmp("both.csv", csv);
    let s = drain(&mut ReplaySource::open(&path, ReplayOptions::default()).unwrap());
    assert_eq!(s[1].tau, vec![6.0]);
    assert_eq!(s[1].current, vec![3.0]);
    assert_eq!(s[1].torque_source, TorqueSource::JointTorque);
}

#[test]
fn error_messages_name_file_line_and_column() {
    let cases: &[(&str, &str, &str)] = &[
        ("t,q_1,q_2,q_3\n0,1,2,3\n0.1,1,2,abc\n", ":3: column \"q_3\": \"abc\" is not a number", "non-numeric"),
        ("t,q_1,q_2\n0,1,2\n0.1,NaN,2\n", ":3: column \"q_1\": \"NaN\" is not finite", "NaN"),
        ("t,q_1,q_2\n0,1,2\n0.1,1,inf\n", ":3: column \"q_2\": \"inf\" is not finite", "inf"),
        ("t,q_1,q_2\n0,1,2\n0.1,1,\n", ":3: column \"q_2\": empty cell is not a number", "empty cell"),
        ("t,q_1,q_2\n0,1,2\n0.1,1,2\n0.2,1\n", ":4: row has 2 fields, the header has 3", "short row"),
        ("t,q_1\n0,1\n0.1,1,7\n", ":3: row has 3 fields, the header has 2", "long row"),
        ("t,q_1\n0,1\n0.1,1\n0.1,1\n", ":4: column \"t\": 0.1 does not increase (previous row has 0.1)", "repeated t"),
        ("t,q_1\n0,1\n0.2,1\n0.1,1\n", ":4: column \"t\": 0.1 does not increase", "t backwards"),
        ("t,q_1,q_3\n0,1,2\n0.1,1,2\n", ": missing column \"q_2\"", "gap in q"),
        ("time,q_1\n0,1\n0.1,1\n", ": missing column \"t\"", "no t"),
        ("t,x_1\n0,1\n0.1,1\n", ": missing column \"q_1\"", "no q"),
        ("t,q_1,q_2,qd_1\n0,1,2,0\n0.1,1,2,0\n", ": missing column \"qd_2\"", "partial qd"),
        ("t,q_1,tau_1,tau_2\n0,1,2,0\n0.1,1,2,0\n", ": column \"tau_2\" but the file has 1 joints", "too many tau"),
        ("t,q_0,q_1\n0,1,2\n0.1,1,2\n", ": column \"q_0\": column families are 1-based", "0-based"),
        ("t,q_1,fext_fx,fext_fy\n0,1,2,0\n0.1,1,2,0\n", ": missing column \"fext_fz\"", "partial wrench"),
        ("t,q_1,q_1\n0,1,2\n0.1,1,2\n", ":1: column \"q_1\" appears twice", "duplicate column"),
        ("t,q_1\n0,1\n", ": 1 data rows: a replay needs at least 2", "one row"),
        (
            "t,q_1,i_1\n0,1,2\n0.1,1,2\n",
            ": the file has motor currents (i_1..i_1) and no joint torques (tau_*): drive gains are needed",
            "no gains",
        ),
    ];
    for (csv, want, what) in cases {
        let path = write_tmp("data.csv", csv.as_bytes());
        let msg = input_error(ReplaySource::open(&path, ReplayOptions::default()));
        let expected = format!("{}{}", path.display(), want);
        assert!(msg.starts_with(&expected), "{what}:\n got  {msg}\n want {expected}…");
    }
}

#[test]
fn the_documented_example_message() {
    let mut csv = String::from("t,q_1,q_2,q_3\n");
    for k in 0..20 {
        let q3 = if k == 15 { "abc".to_string() } else { "0.3".to_string() };
        csv.push_str(&format!("{},0.1,0.2,{q3}\n", k as f64 * 0.01));
    }
    let msg = input_error(ReplaySource::from_csv_bytes("data.csv", csv.as_bytes(), ReplayOptions::default()));
    assert_eq!(msg, "data.csv:17: column \"q_3\": \"abc\" is not a number");
}

#[test]
fn gains_and_joint_count_mismatches() {
    let path = fixture("ur5_standstill_ft_excerpt.csv");
    let msg = input_error(ReplaySource::open(&path, ReplayOptions::default()));
    assert!(msg.contains("drive gains are needed"), "{msg}");
    let msg = input_error(ReplaySource::open(&path, ReplayOptions { drive_gains: Some(vec![1.0; 7]), ..Default::default() }));
    assert!(msg.contains("7 drive gains given for 6 joints"), "{msg}");
    let msg = input_error(ReplaySource::open(
        &path,
        ReplayOptions { drive_gains: Some(vec![1.0, 1.0, f64::NAN, 1.0, 1.0, 1.0]), ..Default::default() },
    ));
    assert!(msg.contains("drive gain of joint 3 is not finite"), "{msg}");
    let msg = input_error(ReplaySource::open(
        &path,
        ReplayOptions { drive_gains: Some(UR5_GAINS.to_vec()), expected_joints: Some(7), ..Default::default() },
    ));
    assert!(msg.contains("has 6 joints") && msg.contains("has 7"), "{msg}");
    assert!(msg.starts_with(&path.display().to_string()), "{msg}");
}

#[test]
fn empty_header_only_missing_and_garbage_files_fail_without_panic() {
    let msg = input_error(ReplaySource::open(write_tmp("empty.csv", b""), ReplayOptions::default()));
    assert!(msg.contains("empty file"), "{msg}");
    let msg = input_error(ReplaySource::open(write_tmp("header.csv", b"t,q_1,q_2\n"), ReplayOptions::default()));
    assert!(msg.contains("0 data rows"), "{msg}");
    assert!(matches!(ReplaySource::open(tmp("does-not-exist.csv"), ReplayOptions::default()), Err(DriveError::Io { .. })));
    // Random bytes, random bytes after a valid header, and invalid UTF-8 in cells.
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut rand_bytes = |n: usize| -> Vec<u8> {
        (0..n)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                state as u8
            })
            .collect()
    };
    for round in 0..100 {
        let garbage = rand_bytes(round * 37);
        let r = ReplaySource::from_csv_bytes("garbage", &garbage, ReplayOptions::default());
        assert!(r.is_err(), "garbage round {round} opened");
        let mut with_header = b"t,q_1,q_2\n0,1,2\n".to_vec();
        with_header.extend(rand_bytes(round * 5));
        let _ = ReplaySource::from_csv_bytes("garbage", &with_header, ReplayOptions::default());
    }
    let msg = input_error(ReplaySource::from_csv_bytes("bad.csv", b"t,q_1\n0,1\n0.1,\xff\xfe\n", ReplayOptions::default()));
    assert!(msg.starts_with("bad.csv:3: column \"q_1\""), "{msg}");
    // An MCAP file that is not one.
    let msg = input_error(ReplaySource::open(write_tmp("fake.mcap", b"\x89MCAP0\r\nrubbish"), ReplayOptions::default()));
    assert!(msg.contains("no wf/{robot}/joint_state"), "{msg}");
}

/// Turns drive samples into the bridge's messages, the way the drive bridge does.
fn to_messages(robot: &str, seq: u64, s: &DriveSample) -> (msg::JointState, Option<msg::Truth>) {
    let header = msg::Header::source(robot, seq, 1_700_000_000_000_000_000 + seq * 1_000_000, s.t);
    let js = s.to_joint_state(header.clone(), false);
    let truth = s.truth.as_ref().map(|t| msg::Truth {
        header: Some(header),
        wrench: t.wrench.map(|w| w.to_vec()).unwrap_or_default(),
        tau_ext: t.tau_ext.clone().unwrap_or_default(),
        contact: t.contact,
        has_wrench: t.wrench.is_some(),
        has_tau_ext: t.tau_ext.is_some(),
    });
    (js, truth)
}

fn record(path: &Path, robot: &str, samples: &[DriveSample], chunk: u64) -> Recorder {
    let mut rec = Recorder::create(
        path,
        RecorderOptions {
            chunk_size_bytes: chunk,
            flush_interval: Duration::from_secs(60),
            compression: Compression::Zstd,
            sync_data: false,
        },
    )
    .unwrap();
    let keys = wrenchflow_offline::keys::Keys::new(robot);
    for (seq, s) in samples.iter().enumerate() {
        let (js, truth) = to_messages(robot, seq as u64, s);
        let ns = js.header.as_ref().unwrap().stamp_ns;
        rec.write_message(&keys.joint_state(), ns, ns, &js).unwrap();
        if let Some(tr) = truth {
            rec.write_message(&keys.truth(), ns, ns, &tr).unwrap();
        }
    }
    rec
}

#[test]
fn mcap_round_trip_gives_identical_samples() {
    for (fixture_name, opts) in
        [("panda_collision_pulse_excerpt.csv", ReplayOptions::default()), ("ur5_standstill_ft_excerpt.csv", gains())]
    {
        let samples = drain(&mut ReplaySource::open(fixture(fixture_name), opts).unwrap());
        let path = tmp("round.mcap");
        record(&path, "arm", &samples, 1 << 16).finish().unwrap();

        let mut back = ReplaySource::open(&path, ReplayOptions::default()).unwrap();
        assert_eq!(back.len(), samples.len(), "{fixture_name}");
        assert_eq!(back.has_truth(), samples[0].truth.is_some());
        assert_eq!(back.n_joints(), samples[0].q.len());
        let replayed = drain(&mut back);
        assert_eq!(replayed, samples, "{fixture_name}");
        back.rewind().unwrap();
        assert_eq!(drain(&mut back), samples);
        // Content, not the name, says MCAP.
        let renamed = tmp("recording.bin");
        std::fs::copy(&path, &renamed).unwrap();
        assert_eq!(drain(&mut ReplaySource::open(&renamed, ReplayOptions::default()).unwrap()), samples);
        let msg = input_error(ReplaySource::open_mcap(&path, ReplayOptions { expected_joints: Some(3), ..Default::default() }));
        assert!(msg.contains("has 3"), "{msg}");
    }
}

#[test]
fn mcap_of_a_killed_recorder_replays_its_flushed_part() {
    let samples = drain(&mut ReplaySource::open(fixture("panda_collision_pulse_excerpt.csv"), ReplayOptions::default()).unwrap());
    let path = tmp("killed.mcap");
    let mut rec = record(&path, "panda", &samples, 8 * 1024);
    // The file as `kill -9` would leave it now: complete chunks only.
    let snapshot = tmp("killed-snapshot.mcap");
    std::fs::copy(&path, &snapshot).unwrap();
    let mut back = ReplaySource::open_mcap(&snapshot, ReplayOptions { robot: Some("panda".into()), ..Default::default() }).unwrap();
    let replayed = drain(&mut back);
    assert!(replayed.len() > 10 && replayed.len() < samples.len(), "{} of {}", replayed.len(), samples.len());
    // A joint state whose truth fell in the lost chunk may come back without truth; the
    // rest is identical, in order.
    for (r, s) in replayed.iter().zip(&samples) {
        assert_eq!(r.q, s.q);
        assert_eq!(r.t, s.t);
        if r.truth.is_some() {
            assert_eq!(r.truth, s.truth);
        }
    }
    rec.flush().unwrap();
    drop(rec);

    let msg = input_error(ReplaySource::open_mcap(&path, ReplayOptions { robot: Some("ur5".into()), ..Default::default() }));
    assert!(msg.contains("no wf/{robot}/joint_state") || msg.contains("0 samples on wf/ur5/joint_state"), "{msg}");
}
