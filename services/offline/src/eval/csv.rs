//! Reads the columns a caller asks for, by name, from a CSV with one header row.
//!
//! Columns the caller does not ask for are never parsed (the data README: "a reader takes
//! the columns it knows by name and ignores the rest"), so a text column elsewhere in a
//! recording is not an error. Every error names the file, the 1-based line and the column.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::EvalError;

/// The selected numeric columns of one CSV file, column-major.
#[derive(Debug, Clone)]
pub struct Table {
    pub path: PathBuf,
    /// Every header name of the file, in file order (also the ones not read).
    pub headers: Vec<String>,
    names: HashMap<String, usize>,
    cols: Vec<Vec<f64>>,
    /// 1-based file line of every row, for error messages about a row.
    pub lines: Vec<u64>,
}

impl Table {
    /// Reads `path`, parsing every column whose name `wanted` accepts as f64 ("nan" and
    /// "inf" parse, and are left to the caller to count; an empty field is an error).
    pub fn read(path: &Path, wanted: impl Fn(&str) -> bool) -> Result<Table, EvalError> {
        let file = std::fs::File::open(path).map_err(|e| EvalError::Io { path: path.to_path_buf(), source: e })?;
        Self::from_reader(path, file, wanted)
    }

    /// As [`Table::read`] from any reader; `path` only names the source in errors.
    pub fn from_reader<R: std::io::Read>(path: &Path, rdr: R, wanted: impl Fn(&str) -> bool) -> Result<Table, EvalError> {
        let mut reader = csv::ReaderBuilder::new().has_headers(true).flexible(false).trim(csv::Trim::All).from_reader(rdr);
        let headers: Vec<String> = reader.headers().map_err(|e| csv_error(path, &e))?.iter().map(str::to_string).collect();
        if headers.is_empty() || headers.iter().all(|h| h.is_empty()) {
            return Err(EvalError::Csv { path: path.to_path_buf(), line: 1, column: None, message: "no header row".into() });
        }
        let mut names = HashMap::new();
        let mut selected = Vec::new(); // (file column index, table column index)
        for (i, h) in headers.iter().enumerate() {
            if !wanted(h) {
                continue;
            }
            if names.insert(h.clone(), selected.len()).is_some() {
                return Err(EvalError::Csv {
                    path: path.to_path_buf(),
                    line: 1,
                    column: Some(h.clone()),
                    message: "column name appears twice in the header".into(),
                });
            }
            selected.push(i);
        }
        let mut cols = vec![Vec::new(); selected.len()];
        let mut lines = Vec::new();
        let mut record = csv::StringRecord::new();
        loop {
            match reader.read_record(&mut record) {
                Ok(false) => break,
                Ok(true) => {}
                Err(e) => return Err(csv_error(path, &e)),
            }
            let line = record.position().map(|p| p.line()).unwrap_or(0);
            for (k, &i) in selected.iter().enumerate() {
                let field = record.get(i).unwrap_or("");
                let v: f64 = field.parse().map_err(|_| EvalError::Csv {
                    path: path.to_path_buf(),
                    line,
                    column: Some(headers[i].clone()),
                    message: if field.is_empty() { "empty field".into() } else { format!("`{field}` is not a number") },
                })?;
                cols[k].push(v);
            }
            lines.push(line);
        }
        Ok(Table { path: path.to_path_buf(), headers, names, cols, lines })
    }

    /// A table built in memory from named columns of equal length (e.g. the rows of an
    /// estimate, scored without a round trip through a file); `path` only names it in
    /// messages, and row k is reported as line k + 2 (as if under one header line).
    pub fn from_columns(path: &Path, columns: Vec<(String, Vec<f64>)>) -> Result<Table, EvalError> {
        let len = columns.first().map_or(0, |c| c.1.len());
        let mut names = HashMap::new();
        let mut headers = Vec::with_capacity(columns.len());
        let mut cols = Vec::with_capacity(columns.len());
        for (name, col) in columns {
            let bad = |message: String| EvalError::Csv { path: path.to_path_buf(), line: 1, column: Some(name.clone()), message };
            if col.len() != len {
                return Err(bad(format!("column has {} values, the first {len}", col.len())));
            }
            if names.insert(name.clone(), cols.len()).is_some() {
                return Err(bad("column name appears twice".into()));
            }
            headers.push(name);
            cols.push(col);
        }
        Ok(Table { path: path.to_path_buf(), headers, names, cols, lines: (2..len as u64 + 2).collect() })
    }

    pub fn len(&self) -> usize {
        self.lines.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }

    pub fn has(&self, name: &str) -> bool {
        self.names.contains_key(name)
    }

    /// The column `name` if it was read.
    pub fn col(&self, name: &str) -> Option<&[f64]> {
        self.names.get(name).map(|&k| self.cols[k].as_slice())
    }

    /// The column `name`, or an error naming the file and the column.
    pub fn require(&self, name: &str) -> Result<&[f64], EvalError> {
        self.col(name).ok_or_else(|| EvalError::MissingColumn { path: self.path.clone(), column: name.to_string() })
    }

    /// How many columns `{prefix}1, {prefix}2, …` exist without a gap (a 1-based family).
    pub fn family_len(&self, prefix: &str) -> usize {
        (1..).take_while(|i| self.has(&format!("{prefix}{i}"))).count()
    }

    /// Line of row `k` (0 if out of range, never panics).
    pub fn line(&self, k: usize) -> u64 {
        self.lines.get(k).copied().unwrap_or(0)
    }
}

fn csv_error(path: &Path, e: &csv::Error) -> EvalError {
    let line = e.position().map(|p| p.line()).unwrap_or(0);
    let message = match e.kind() {
        csv::ErrorKind::UnequalLengths { expected_len, len, .. } => {
            format!("row has {len} fields, the header has {expected_len}")
        }
        csv::ErrorKind::Utf8 { .. } => "not valid UTF-8".to_string(),
        _ => e.to_string(),
    };
    EvalError::Csv { path: path.to_path_buf(), line, column: None, message }
}
