//! Records a run of the built-in simulator as a recording CSV with ground truth (the
//! columns of `../shared/data/README.md`: t, q_i, qd_i, tau_i, fext_*, tau_ext_i, contact),
//! so `wrenchflow estimate` / `eval` score an estimator on any scenario.
//!
//! Run: `cargo run -p wrenchflow-offline --example sim_record -- SCENARIO OUT.csv`
//! (SCENARIO a built-in name or a TOML path, e.g. `services/offline/scenarios/panda_probing.toml`).

use std::io::Write;

use wrenchflow_offline::drive::{DriveSample, DriveSource};
use wrenchflow_offline::sim::{Scenario, Simulator};

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [scenario, out] = args.as_slice() else {
        return Err("usage: sim_record SCENARIO OUT.csv".into());
    };
    let sc = Scenario::load(scenario).map_err(|e| e.to_string())?;
    if sc.duration_s.is_none() {
        return Err(format!("scenario {scenario} has no duration_s: it would run forever"));
    }
    let mut sim = Simulator::from_scenario(sc).map_err(|e| e.to_string())?;
    let n = sim.n_joints();
    let file = std::fs::File::create(out).map_err(|e| format!("{out}: {e}"))?;
    let mut w = std::io::BufWriter::new(file);
    let mut header = vec!["t".to_string()];
    for fam in ["q", "qd", "tau"] {
        header.extend((1..=n).map(|i| format!("{fam}_{i}")));
    }
    header.extend(["fext_fx", "fext_fy", "fext_fz", "fext_mx", "fext_my", "fext_mz"].map(String::from));
    header.extend((1..=n).map(|i| format!("tau_ext_{i}")));
    header.push("contact".into());
    let io = |e: std::io::Error| format!("{out}: {e}");
    writeln!(w, "{}", header.join(",")).map_err(io)?;
    let mut s = DriveSample::with_joints(n);
    let mut rows = 0u64;
    while sim.next_sample(&mut s).map_err(|e| e.to_string())? {
        let truth = s.truth.as_ref().ok_or("the simulator gave a sample without truth")?;
        let wrench = truth.wrench.unwrap_or([0.0; 6]);
        let zeros = vec![0.0; n];
        let tau_ext = truth.tau_ext.as_ref().unwrap_or(&zeros);
        write!(w, "{:?}", s.t).map_err(io)?;
        for v in s.q.iter().chain(&s.qd).chain(&s.tau).chain(&wrench).chain(tau_ext) {
            write!(w, ",{v:?}").map_err(io)?;
        }
        writeln!(w, ",{}", truth.contact as u8).map_err(io)?;
        rows += 1;
    }
    w.flush().map_err(io)?;
    eprintln!("{out}: {rows} samples of {n} joints");
    Ok(())
}
