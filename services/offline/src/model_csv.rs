//! Core of the `wrenchflow model` command: evaluate the rigid-body model on every row of
//! a CSV.
//!
//! Input: a header row with `q_i`, `qd_i`, `qdd_i` for i = 1..n (any order; other
//! columns ignored). Output columns, all 1-based:
//! `tau_i` (RNEA), `g_i`, `c_i` (= C(q,q̇) q̇), `M_i_j` (row i, column j),
//! `J_r_c` (tool Jacobian, LOCAL_WORLD_ALIGNED, rows 1–3 linear, 4–6 angular),
//! `x, y, z` (tool position) and `r_11 … r_33` (`world_R_tool`, row-major).
//! Numbers are written with Rust's shortest round-trip formatting (`{:?}`), so parsing
//! them back gives the identical f64.
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

use nalgebra::DMatrix;

use crate::model::{coriolis_times_qd, crba, gravity, rnea, tool_jacobian, tool_pose, Data, Robot};

/// Errors of [`run_model_csv`]; each names the file, and for bad data the line and column.
#[derive(Debug, thiserror::Error)]
pub enum CsvError {
    #[error("{file}: {msg}")]
    Io { file: String, msg: String },
    #[error("{file}: missing column `{column}` (the robot has {n} joints: q_1..q_{n}, qd_1..qd_{n}, qdd_1..qdd_{n} are required)")]
    MissingColumn { file: String, column: String, n: usize },
    #[error("{file}: line {line}, column `{column}`: {msg}")]
    Cell { file: String, line: u64, column: String, msg: String },
    #[error("{file}: line {line}: {msg}")]
    Row { file: String, line: u64, msg: String },
}

/// Evaluate the model of `robot` on every row of `input` and write `output`. Returns the
/// number of data rows written.
pub fn run_model_csv(robot: &Robot, input: &Path, output: &Path) -> Result<usize, CsvError> {
    let in_name = input.display().to_string();
    let out_name = output.display().to_string();
    let rdr = std::fs::File::open(input).map_err(|e| CsvError::Io { file: in_name.clone(), msg: e.to_string() })?;
    let create = || std::fs::File::create(output).map_err(|e| CsvError::Io { file: out_name.clone(), msg: format!("cannot create: {e}") });
    run_model_csv_io(robot, &in_name, rdr, &out_name, create)
}

/// [`run_model_csv`] from any reader into the writer `output` opens, which it calls only
/// once the input's header is good (a bad input leaves an existing output alone); the
/// names stand for them in errors.
pub fn run_model_csv_io<R: std::io::Read, W: std::io::Write>(
    robot: &Robot,
    in_name: &str,
    input: R,
    out_name: &str,
    output: impl FnOnce() -> Result<W, CsvError>,
) -> Result<usize, CsvError> {
    let (in_name, out_name) = (in_name.to_string(), out_name.to_string());
    let model = &robot.model;
    let n = model.nv;

    let mut rdr = csv::ReaderBuilder::new().has_headers(true).trim(csv::Trim::All).from_reader(input);
    let headers = rdr.headers().map_err(|e| CsvError::Io { file: in_name.clone(), msg: e.to_string() })?.clone();
    // Column index of q_i, qd_i, qdd_i (family k, joint i) → cols[k * n + i].
    let mut cols = Vec::with_capacity(3 * n);
    let mut names = Vec::with_capacity(3 * n);
    for fam in ["q", "qd", "qdd"] {
        for i in 1..=n {
            let name = format!("{fam}_{i}");
            let idx = headers.iter().position(|h| h == name).ok_or_else(|| CsvError::MissingColumn {
                file: in_name.clone(),
                column: name.clone(),
                n,
            })?;
            cols.push(idx);
            names.push(name);
        }
    }

    let mut w = std::io::BufWriter::new(output()?);
    let wr_err = |e: std::io::Error| CsvError::Io { file: out_name.clone(), msg: format!("cannot write: {e}") };
    w.write_all(header_line(n).as_bytes()).map_err(wr_err)?;

    let mut data = Data::new(model);
    let mut jac = DMatrix::zeros(6, n);
    let mut x = vec![0.0; 3 * n];
    let mut line = String::new();
    let mut record = csv::StringRecord::new();
    let mut rows = 0usize;
    loop {
        match rdr.read_record(&mut record) {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => {
                let line = e.position().map_or(0, |p| p.line());
                return Err(CsvError::Row { file: in_name.clone(), line, msg: e.to_string() });
            }
        }
        let line_no = record.position().map_or(0, |p| p.line());
        for (k, &c) in cols.iter().enumerate() {
            let cell = record.get(c).unwrap_or("");
            let cell_err = |msg: String| CsvError::Cell { file: in_name.clone(), line: line_no, column: names[k].clone(), msg };
            let v: f64 = cell.parse().map_err(|_| cell_err(format!("`{cell}` is not a number")))?;
            if !v.is_finite() {
                return Err(cell_err(format!("`{cell}` is not finite")));
            }
            x[k] = v;
        }
        let (q, rest) = x.split_at(n);
        let (qd, qdd) = rest.split_at(n);

        line.clear();
        push_vec(&mut line, rnea(model, &mut data, q, qd, qdd).as_slice());
        push_vec(&mut line, gravity(model, &mut data, q).as_slice());
        push_vec(&mut line, coriolis_times_qd(model, &mut data, q, qd).as_slice());
        let m = crba(model, &mut data, q);
        for i in 0..n {
            for j in 0..n {
                push(&mut line, m[(i, j)]);
            }
        }
        tool_jacobian(model, &mut data, q, &mut jac);
        for r in 0..6 {
            for c in 0..n {
                push(&mut line, jac[(r, c)]);
            }
        }
        // tool_jacobian ran forward kinematics on q.
        let (p, rot) = tool_pose(model, &data);
        for v in p.iter() {
            push(&mut line, *v);
        }
        for r in 0..3 {
            for c in 0..3 {
                push(&mut line, rot[(r, c)]);
            }
        }
        line.pop(); // trailing comma
        line.push('\n');
        w.write_all(line.as_bytes()).map_err(wr_err)?;
        rows += 1;
    }
    w.flush().map_err(wr_err)?;
    Ok(rows)
}

/// Output header for `n` joints.
pub fn header_line(n: usize) -> String {
    let mut h = Vec::new();
    for fam in ["tau", "g", "c"] {
        h.extend((1..=n).map(|i| format!("{fam}_{i}")));
    }
    for i in 1..=n {
        h.extend((1..=n).map(|j| format!("M_{i}_{j}")));
    }
    for r in 1..=6 {
        h.extend((1..=n).map(|c| format!("J_{r}_{c}")));
    }
    h.extend(["x", "y", "z"].map(String::from));
    for r in 1..=3 {
        h.extend((1..=3).map(|c| format!("r_{r}{c}")));
    }
    let mut s = h.join(",");
    s.push('\n');
    s
}

#[inline]
fn push(line: &mut String, v: f64) {
    let _ = write!(line, "{v:?},");
}

#[inline]
fn push_vec(line: &mut String, v: &[f64]) {
    for x in v {
        push(line, *x);
    }
}
