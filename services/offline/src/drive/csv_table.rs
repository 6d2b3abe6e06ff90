//! A CSV file of named numeric columns, read whole and validated up front, with errors
//! that point at `file:line: column "name"` (the header is line 1).
//!
//! Only the columns a reader asks for are parsed as numbers, so extra (even non-numeric)
//! columns are ignored, as `shared/data/README.md` asks of every reader.

use std::collections::HashMap;
use std::path::Path;

use super::DriveError;

/// The raw cells of a CSV file: its header and its rows, kept as text until a reader asks
/// for a column.
#[derive(Debug, Clone)]
pub struct CsvTable {
    /// How the file is named in error messages (the path as given).
    name: String,
    columns: Vec<String>,
    index: HashMap<String, usize>,
    /// Row-major cells, `columns.len()` per row.
    cells: Vec<String>,
    /// 1-based line of each row in the file.
    lines: Vec<u64>,
}

impl CsvTable {
    /// Reads the whole file. Every row must have exactly as many fields as the header.
    pub fn read(path: &Path) -> Result<Self, DriveError> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| DriveError::Io { path: name.clone(), source })?;
        Self::parse(&name, &bytes)
    }

    /// Parses CSV text already in memory; `name` is used in error messages.
    pub fn parse(name: &str, bytes: &[u8]) -> Result<Self, DriveError> {
        let err = |line: u64, msg: String| DriveError::Input(format!("{name}:{line}: {msg}"));
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(true)
            // Short rows are reported by us, with the line and the counts.
            .flexible(true)
            .trim(csv::Trim::All)
            .from_reader(bytes);
        let header =
            reader.byte_headers().map_err(|e| err(e.position().map_or(1, |p| p.line()), format!("cannot read the header: {e}")))?.clone();
        if header.is_empty() || (header.len() == 1 && header[0].is_empty()) {
            return Err(DriveError::Input(format!("{name}: empty file (no header row)")));
        }
        let mut columns = Vec::with_capacity(header.len());
        let mut index = HashMap::with_capacity(header.len());
        for (i, field) in header.iter().enumerate() {
            let col = String::from_utf8_lossy(field).into_owned();
            if let Some(first) = index.insert(col.clone(), i) {
                return Err(err(1, format!("column \"{col}\" appears twice (fields {} and {})", first + 1, i + 1)));
            }
            columns.push(col);
        }

        let width = columns.len();
        let mut cells = Vec::new();
        let mut lines = Vec::new();
        let mut record = csv::ByteRecord::new();
        loop {
            match reader.read_byte_record(&mut record) {
                Ok(false) => break,
                Ok(true) => {}
                Err(e) => {
                    let line = e.position().map_or(0, |p| p.line());
                    return Err(err(line, format!("malformed CSV: {e}")));
                }
            }
            let line = record.position().map_or(0, |p| p.line());
            if record.len() != width {
                return Err(err(line, format!("row has {} fields, the header has {width}", record.len())));
            }
            for field in record.iter() {
                cells.push(String::from_utf8_lossy(field).into_owned());
            }
            lines.push(line);
        }
        Ok(CsvTable { name: name.to_string(), columns, index, cells, lines })
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn columns(&self) -> &[String] {
        &self.columns
    }
    pub fn rows(&self) -> usize {
        self.lines.len()
    }
    pub fn has(&self, column: &str) -> bool {
        self.index.contains_key(column)
    }
    /// 1-based file line of a data row.
    pub fn line(&self, row: usize) -> u64 {
        self.lines.get(row).copied().unwrap_or(0)
    }

    /// An `Input` error at a data row and column, in the house format.
    pub fn error_at(&self, row: usize, column: &str, what: &str) -> DriveError {
        DriveError::Input(format!("{}:{}: column \"{column}\": {what}", self.name, self.line(row)))
    }

    /// Parses the named columns as finite numbers, row by row so the first bad cell in file
    /// order is the one reported. Returns one row-major block per requested group:
    /// `groups[g]` lists the columns of group g, and the result's `g`-th vector holds
    /// `rows × groups[g].len()` values.
    pub fn numeric_groups(&self, groups: &[&[String]]) -> Result<Vec<Vec<f64>>, DriveError> {
        let mut idx: Vec<Vec<usize>> = Vec::with_capacity(groups.len());
        for g in groups {
            let mut v = Vec::with_capacity(g.len());
            for col in g.iter() {
                match self.index.get(col.as_str()) {
                    Some(&i) => v.push(i),
                    None => return Err(DriveError::Input(format!("{}: missing column \"{col}\"", self.name))),
                }
            }
            idx.push(v);
        }
        let width = self.columns.len();
        let mut out: Vec<Vec<f64>> = idx.iter().map(|v| Vec::with_capacity(v.len() * self.rows())).collect();
        for row in 0..self.rows() {
            let cells = &self.cells[row * width..(row + 1) * width];
            for (g, cols) in idx.iter().enumerate() {
                for &c in cols {
                    let cell = &cells[c];
                    let value = parse_number(cell).map_err(|what| self.error_at(row, &self.columns[c], &what))?;
                    out[g].push(value);
                }
            }
        }
        Ok(out)
    }
}

/// A finite number, or why not (in the words of the error message).
fn parse_number(cell: &str) -> Result<f64, String> {
    if cell.is_empty() {
        return Err("empty cell is not a number".to_string());
    }
    match cell.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("{cell:?} is not finite")),
        Err(_) => Err(format!("{:?} is not a number", truncate(cell, 40))),
    }
}

/// Garbage cells can be long; an error message should stay one readable line.
fn truncate(s: &str, max_chars: usize) -> String {
    if s.chars().count() <= max_chars {
        s.to_string()
    } else {
        let mut t: String = s.chars().take(max_chars).collect();
        t.push('…');
        t
    }
}

/// The 1-based indices of a column family `prefix_1 .. prefix_n` present in `columns`:
/// a column belongs to family `q` when it is `q_` followed by digits only, so `q_target_1`
/// is not in `q` and `tau_ext_1` is not in `tau`. Index 0 is reported, as families are
/// 1-based.
pub fn family_indices(columns: &[String], prefix: &str) -> Vec<u64> {
    let mut v: Vec<u64> = columns
        .iter()
        .filter_map(|c| {
            let rest = c.strip_prefix(prefix)?.strip_prefix('_')?;
            // `q_01` is not `q_1`: two spellings of one index would be ambiguous.
            let leading_zero = rest.len() > 1 && rest.starts_with('0');
            if rest.is_empty() || !rest.bytes().all(|b| b.is_ascii_digit()) || rest.len() > 9 || leading_zero {
                return None;
            }
            rest.parse::<u64>().ok()
        })
        .collect();
    v.sort_unstable();
    v
}

/// The column names of a family with `n` members: `q_1 .. q_n`.
pub fn family_names(prefix: &str, n: usize) -> Vec<String> {
    (1..=n).map(|i| format!("{prefix}_{i}")).collect()
}
