//! Gradient-boosted regression trees (paper 003: XGBoost per joint on (q, q̇) → τ),
//! trained here in Rust with XGBoost's second-order boosting on the squared loss, or
//! imported from an XGBoost JSON model (`xgboost.rs`).
//!
//! Training (Chen & Guestrin 2016, eqs. 5–7, with g = ŷ − y and h = 1 for the squared
//! loss): each round fits one tree to the gradients; a leaf's weight is −G/(H + λ) scaled
//! by the learning rate η, a split's gain ½[G_L²/(H_L+λ) + G_R²/(H_R+λ) − G²/(H+λ)] − γ.
//! Splits are searched on histograms (XGBoost's `tree_method = "hist"`): every input is cut
//! once into at most `max_bins` quantile bins before boosting. Choices where the paper and
//! XGBoost leave room: thresholds are midpoints between adjacent distinct sample values (so
//! `x < threshold` puts exactly the training points of the lower bins left), row subsampling
//! is without replacement per tree, column subsampling per tree, trees grow depth-wise to
//! `max_depth`, and ties between equal gains go to the lower input index and lower bin —
//! with a seeded ChaCha RNG that makes training bit-for-bit deterministic.
//!
//! Inference walks each tree from the root (`x < threshold` → left, NaN → the node's
//! default side), allocation-free.

use std::path::Path;

use rand::seq::index::sample as sample_indices;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Marks a leaf in `Node::feature`.
const LEAF: u16 = u16::MAX;

/// One node of a tree; a leaf when `feature == LEAF`, its weight in `value`. 16 bytes:
/// the two children are adjacent (right = left + 1), so a step reads one index, and four
/// nodes share a cache line. 6×300 trees of depth 6 are ≈ 3.6 MB instead of 7.3 MB at the
/// 32 bytes a node with two indices took, and inference is memory-bound.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Node {
    /// Split threshold (`x < threshold` goes left), or the leaf's weight.
    value: f64,
    /// Index of the left child; the right one is `left + 1`.
    left: u32,
    feature: u16,
    default_left: bool,
}

impl Node {
    const fn leaf(value: f64) -> Node {
        Node { value, left: 0, feature: LEAF, default_left: false }
    }
}

/// Inputs a tree can index (`feature` is a u16 with LEAF reserved).
pub const MAX_INPUTS: usize = LEAF as usize;

/// A regression tree, nodes stored flat in breadth-first order with each node's children
/// adjacent; children always come after their parent, so a walk from the root ends.
#[derive(Debug, Clone, PartialEq)]
pub struct Tree {
    nodes: Vec<Node>,
}

/// How a tree's arithmetic is done: `F64` for trees trained here, `F32` to reproduce
/// XGBoost, which compares `f32` inputs with `f32` thresholds and sums `f32` leaves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    #[default]
    F64,
    F32,
}

impl Tree {
    pub fn n_nodes(&self) -> usize {
        self.nodes.len()
    }

    /// The leaf weight for input `x`.
    #[inline]
    pub fn predict(&self, x: &[f64]) -> f64 {
        let mut i = 0usize;
        loop {
            let n = &self.nodes[i];
            if n.feature == LEAF {
                return n.value;
            }
            let v = x[n.feature as usize];
            let left = if v.is_nan() { n.default_left } else { v < n.value };
            i = n.left as usize + usize::from(!left);
        }
    }

    /// The same in XGBoost's single precision: the input is rounded to `f32` before the
    /// comparison (thresholds of an imported tree are `f32` values already).
    #[inline]
    fn predict_f32(&self, x: &[f64]) -> f32 {
        let mut i = 0usize;
        loop {
            let n = &self.nodes[i];
            if n.feature == LEAF {
                return n.value as f32;
            }
            let v = x[n.feature as usize] as f32;
            let left = if v.is_nan() { n.default_left } else { v < n.value as f32 };
            i = n.left as usize + usize::from(!left);
        }
    }

    /// Builds a tree from XGBoost-style parallel arrays, checking every index so a broken
    /// model file fails to load instead of panicking or looping at run time. `what` names
    /// the tree in errors (e.g. `outputs[2].trees[5]`).
    pub fn from_arrays(
        what: &str,
        n_inputs: usize,
        split_feature: &[i64],
        value: &[f64],
        left: &[i64],
        right: &[i64],
        default_left: &[bool],
    ) -> Result<Tree, String> {
        let m = split_feature.len();
        if m == 0 {
            return Err(format!("{what}: a tree without nodes"));
        }
        for (name, len) in [("value", value.len()), ("left", left.len()), ("right", right.len()), ("default_left", default_left.len())] {
            if len != m {
                return Err(format!("{what}.{name} has {len} entries, split_feature has {m}"));
            }
        }
        if n_inputs > MAX_INPUTS {
            return Err(format!("{what}: {n_inputs} inputs, a tree indexes at most {MAX_INPUTS}"));
        }
        for i in 0..m {
            if !value[i].is_finite() {
                return Err(format!("{what}.value[{i}] is not finite"));
            }
            if left[i] < 0 {
                if right[i] >= 0 {
                    return Err(format!("{what}: node {i} has right child {} but no left child", right[i]));
                }
                continue;
            }
            for (name, c) in [("left", left[i]), ("right", right[i])] {
                if c <= i as i64 || c >= m as i64 {
                    return Err(format!("{what}.{name}[{i}] = {c} is not a later node of the {m}"));
                }
            }
            if left[i] == right[i] {
                return Err(format!("{what}: node {i} has the same left and right child {}", left[i]));
            }
            let f = split_feature[i];
            if f < 0 || f >= n_inputs as i64 {
                return Err(format!("{what}.split_feature[{i}] = {f}: the model has {n_inputs} inputs"));
            }
        }
        // Lay the nodes out breadth-first from the root with each node's two children
        // adjacent (what `Node` assumes); nodes no path reaches are dropped.
        let mut new_of = vec![usize::MAX; m];
        new_of[0] = 0;
        let mut nodes = vec![Node::leaf(0.0)];
        let mut queue = std::collections::VecDeque::from([0usize]);
        while let Some(old) = queue.pop_front() {
            let at = new_of[old];
            if left[old] < 0 {
                nodes[at] = Node::leaf(value[old]);
                continue;
            }
            let li = nodes.len();
            nodes.extend([Node::leaf(0.0), Node::leaf(0.0)]);
            for (k, c) in [left[old] as usize, right[old] as usize].into_iter().enumerate() {
                if new_of[c] != usize::MAX {
                    return Err(format!("{what}: node {c} is the child of two nodes"));
                }
                new_of[c] = li + k;
                queue.push_back(c);
            }
            let left_index = u32::try_from(li).map_err(|_| format!("{what}: more than 2^32 nodes"))?;
            nodes[at] = Node { value: value[old], left: left_index, feature: split_feature[old] as u16, default_left: default_left[old] };
        }
        Ok(Tree { nodes })
    }
}

/// The trees of one output plus its base score.
#[derive(Debug, Clone, PartialEq)]
pub struct Ensemble {
    pub base_score: f64,
    pub trees: Vec<Tree>,
    pub precision: Precision,
}

impl Ensemble {
    #[inline]
    pub fn predict(&self, x: &[f64]) -> f64 {
        match self.precision {
            Precision::F64 => self.trees.iter().fold(self.base_score, |s, t| s + t.predict(x)),
            // Summed in f32 from the base score, tree by tree, as XGBoost's CPU predictor.
            Precision::F32 => self.trees.iter().fold(self.base_score as f32, |s, t| s + t.predict_f32(x)) as f64,
        }
    }
}

/// Options of `train` (XGBoost's names in brackets).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GbtOptions {
    /// Boosting rounds [num_boost_round].
    pub n_trees: usize,
    /// [max_depth]
    pub max_depth: usize,
    /// Shrinkage of every leaf [eta].
    pub learning_rate: f64,
    /// Least hessian sum (= samples, squared loss) in a child [min_child_weight].
    pub min_child_weight: f64,
    /// L2 penalty on leaf weights [lambda].
    pub lambda: f64,
    /// Least loss reduction of a split [gamma].
    pub gamma: f64,
    /// Share of the rows each tree sees [subsample].
    pub subsample: f64,
    /// Share of the inputs each tree may split on [colsample_bytree].
    pub colsample_bytree: f64,
    /// Histogram bins per input [max_bin].
    pub max_bins: usize,
    pub seed: u64,
}

impl Default for GbtOptions {
    /// Paper 003's best combination (its table 2, rank 2: depth 10, η 0.1, min-child 5,
    /// subsample 0.92, colsample 0.96, γ 0.31) scaled to recordings of 10⁴–10⁵ rows
    /// rather than its 2·10⁷: depth 6 (a depth-10 tree has more leaves than such a file
    /// has distinct states) and 300 rounds at η 0.1.
    fn default() -> Self {
        GbtOptions {
            n_trees: 300,
            max_depth: 6,
            learning_rate: 0.1,
            min_child_weight: 5.0,
            lambda: 1.0,
            gamma: 0.0,
            subsample: 0.9,
            colsample_bytree: 1.0,
            max_bins: 256,
            seed: 0,
        }
    }
}

impl GbtOptions {
    pub fn check(&self) -> Result<(), String> {
        let bad = |what: &str, v: String| Err(format!("gbt option {what} = {v}"));
        if self.n_trees == 0 {
            return bad("n_trees", "0: needs at least one tree".into());
        }
        if self.max_depth == 0 || self.max_depth > 20 {
            return bad("max_depth", format!("{}: must be 1..=20", self.max_depth));
        }
        if !(self.learning_rate > 0.0 && self.learning_rate <= 1.0) {
            return bad("learning_rate", format!("{}: must be in (0, 1]", self.learning_rate));
        }
        for (w, v) in [("min_child_weight", self.min_child_weight), ("lambda", self.lambda), ("gamma", self.gamma)] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(w, format!("{v}: must be ≥ 0"));
            }
        }
        for (w, v) in [("subsample", self.subsample), ("colsample_bytree", self.colsample_bytree)] {
            if !(v > 0.0 && v <= 1.0) {
                return bad(w, format!("{v}: must be in (0, 1]"));
            }
        }
        if !(2..=65536).contains(&self.max_bins) {
            return bad("max_bins", format!("{}: must be 2..=65536", self.max_bins));
        }
        Ok(())
    }
}

/// Training rows: `x` row-major (`rows × n_inputs`), one target per row.
pub struct Dataset<'a> {
    pub n_inputs: usize,
    pub x: &'a [f64],
    pub y: &'a [f64],
}

/// Quantile cut points of one input: bin k holds cuts[k-1] ≤ x < cuts[k].
fn quantile_cuts(values: &mut [f64], max_bins: usize) -> Vec<f64> {
    values.sort_by(|a, b| a.total_cmp(b));
    let m = values.len();
    let mut cuts: Vec<f64> = Vec::new();
    for b in 1..max_bins {
        let k = (b * m) / max_bins;
        if k == 0 || k >= m {
            continue;
        }
        // Midpoint between the two distinct values around the quantile, so unseen inputs
        // fall on the side of their nearer training value.
        let (lo, hi) = (values[k - 1], values[k]);
        if hi > lo {
            let c = 0.5 * (lo + hi);
            if cuts.last().is_none_or(|&l| c > l) {
                cuts.push(c);
            }
        }
    }
    cuts
}

fn bin_of(cuts: &[f64], x: f64) -> u16 {
    cuts.partition_point(|&c| c <= x) as u16
}

#[derive(Clone, Copy, Default)]
struct Bin {
    g: f64,
    h: f64,
}

struct Split {
    gain: f64,
    feature: usize,
    bin: usize,
}

/// Fits one output's ensemble. Errors on an empty or non-finite dataset.
pub fn train(data: &Dataset<'_>, opts: &GbtOptions) -> Result<Ensemble, String> {
    opts.check()?;
    let d = data.n_inputs;
    if d == 0 || data.x.len() != data.y.len() * d {
        return Err(format!("dataset: {} inputs for {} rows × {d} columns", data.x.len(), data.y.len()));
    }
    if d > MAX_INPUTS {
        return Err(format!("dataset: {d} inputs, a tree indexes at most {MAX_INPUTS}"));
    }
    let m = data.y.len();
    if m < 2 {
        return Err(format!("dataset: {m} rows, needs at least 2"));
    }
    if let Some(k) = data.x.iter().position(|v| !v.is_finite()) {
        return Err(format!("dataset: input row {} column {} is not finite", k / d, k % d));
    }
    if let Some(k) = data.y.iter().position(|v| !v.is_finite()) {
        return Err(format!("dataset: target row {k} is not finite"));
    }
    // Bin every input once.
    let mut cuts = Vec::with_capacity(d);
    let mut col = vec![0.0; m];
    for f in 0..d {
        for r in 0..m {
            col[r] = data.x[r * d + f];
        }
        cuts.push(quantile_cuts(&mut col, opts.max_bins));
    }
    let n_bins: Vec<usize> = cuts.iter().map(|c| c.len() + 1).collect();
    let offset: Vec<usize> = n_bins
        .iter()
        .scan(0, |s, &b| {
            let o = *s;
            *s += b;
            Some(o)
        })
        .collect();
    let total_bins: usize = n_bins.iter().sum();
    let mut bins = vec![0u16; m * d];
    for r in 0..m {
        for f in 0..d {
            bins[r * d + f] = bin_of(&cuts[f], data.x[r * d + f]);
        }
    }

    let base_score = data.y.iter().sum::<f64>() / m as f64;
    let mut pred = vec![base_score; m];
    let mut grad = vec![0.0; m];
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let n_rows = ((opts.subsample * m as f64).round() as usize).clamp(1, m);
    let n_cols = ((opts.colsample_bytree * d as f64).round() as usize).clamp(1, d);
    let mut trees = Vec::with_capacity(opts.n_trees);
    let mut hist = vec![Bin::default(); total_bins];
    let lambda = opts.lambda;
    let score = |g: f64, h: f64| g * g / (h + lambda);

    for _ in 0..opts.n_trees {
        for r in 0..m {
            grad[r] = pred[r] - data.y[r];
        }
        let mut rows: Vec<u32> = if n_rows == m {
            (0..m as u32).collect()
        } else {
            let mut v: Vec<u32> = sample_indices(&mut rng, m, n_rows).into_iter().map(|i| i as u32).collect();
            v.sort_unstable();
            v
        };
        let mut features: Vec<usize> = if n_cols == d {
            (0..d).collect()
        } else {
            let mut v = sample_indices(&mut rng, d, n_cols).into_vec();
            v.sort_unstable();
            v
        };
        features.dedup();

        // Depth-wise growth. A node under construction owns a contiguous slice of `rows`.
        struct Pending {
            node: usize,
            start: usize,
            end: usize,
            depth: usize,
            g: f64,
            h: f64,
        }
        let mut nodes: Vec<Node> = Vec::new();
        let g0: f64 = rows.iter().map(|&r| grad[r as usize]).sum();
        let h0 = rows.len() as f64;
        nodes.push(Node::leaf(0.0));
        let mut queue = std::collections::VecDeque::new();
        queue.push_back(Pending { node: 0, start: 0, end: rows.len(), depth: 0, g: g0, h: h0 });
        while let Some(p) = queue.pop_front() {
            let leaf_value = -p.g / (p.h + lambda) * opts.learning_rate;
            nodes[p.node].value = leaf_value;
            if p.depth >= opts.max_depth || p.h < 2.0 * opts.min_child_weight {
                continue;
            }
            for &f in &features {
                hist[offset[f]..offset[f] + n_bins[f]].fill(Bin::default());
            }
            for &r in &rows[p.start..p.end] {
                let r = r as usize;
                let g = grad[r];
                for &f in &features {
                    let b = &mut hist[offset[f] + bins[r * d + f] as usize];
                    b.g += g;
                    b.h += 1.0;
                }
            }
            let parent = score(p.g, p.h);
            let mut best: Option<Split> = None;
            for &f in &features {
                let (mut gl, mut hl) = (0.0, 0.0);
                // Split after bin k: bins 0..=k left.
                for k in 0..n_bins[f] - 1 {
                    let b = hist[offset[f] + k];
                    gl += b.g;
                    hl += b.h;
                    let (gr, hr) = (p.g - gl, p.h - hl);
                    if hl < opts.min_child_weight || hr < opts.min_child_weight || hl == 0.0 || hr == 0.0 {
                        continue;
                    }
                    let gain = 0.5 * (score(gl, hl) + score(gr, hr) - parent) - opts.gamma;
                    if gain > 0.0 && best.as_ref().is_none_or(|s| gain > s.gain) {
                        best = Some(Split { gain, feature: f, bin: k });
                    }
                }
            }
            let Some(s) = best else { continue };
            // Partition the node's rows in place, stable within each side.
            let slice = &mut rows[p.start..p.end];
            let mut left: Vec<u32> = Vec::with_capacity(slice.len());
            let mut right: Vec<u32> = Vec::with_capacity(slice.len());
            let (mut gl, mut hl) = (0.0, 0.0);
            for &r in slice.iter() {
                if (bins[r as usize * d + s.feature] as usize) <= s.bin {
                    gl += grad[r as usize];
                    hl += 1.0;
                    left.push(r);
                } else {
                    right.push(r);
                }
            }
            let nl = left.len();
            slice[..nl].copy_from_slice(&left);
            slice[nl..].copy_from_slice(&right);
            let (li, ri) = (nodes.len(), nodes.len() + 1);
            nodes.extend([Node::leaf(0.0), Node::leaf(0.0)]);
            // Missing inputs follow the larger child (never seen in training).
            let default_left = hl >= p.h - hl;
            // Children adjacent (ri = li + 1), as `Node` assumes.
            nodes[p.node] = Node { value: cuts[s.feature][s.bin], left: li as u32, feature: s.feature as u16, default_left };
            queue.push_back(Pending { node: li, start: p.start, end: p.start + nl, depth: p.depth + 1, g: gl, h: hl });
            queue.push_back(Pending { node: ri, start: p.start + nl, end: p.end, depth: p.depth + 1, g: p.g - gl, h: p.h - hl });
        }
        let tree = Tree { nodes };
        // Every row, sampled or not, moves by the new tree.
        for r in 0..m {
            pred[r] += tree.predict(&data.x[r * d..(r + 1) * d]);
        }
        trees.push(tree);
    }
    Ok(Ensemble { base_score, trees, precision: Precision::F64 })
}

/// What a model's outputs are: the measured joint torque, or its difference from the
/// rigid-body model (`rnea+gbt`, paper 003's conclusion).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Target {
    Torque,
    Residual,
    /// Imported from XGBoost: the file does not say; the dynamics model named at run time
    /// (`gbt` or `rnea+gbt`) decides.
    Unspecified,
}

/// A multi-output model: one ensemble per output on a shared input vector.
#[derive(Debug, Clone, PartialEq)]
pub struct GbtModel {
    pub n_inputs: usize,
    pub outputs: Vec<Ensemble>,
    pub target: Target,
    /// Free-form provenance (command, files, options, fit) carried in the file.
    pub meta: serde_json::Value,
}

impl GbtModel {
    pub fn n_outputs(&self) -> usize {
        self.outputs.len()
    }
    /// Predicts every output into `out` (length `n_outputs`). Allocation-free.
    pub fn predict_into(&self, x: &[f64], out: &mut [f64]) {
        for (o, e) in out.iter_mut().zip(&self.outputs) {
            *o = e.predict(x);
        }
    }
    pub fn n_trees(&self) -> usize {
        self.outputs.iter().map(|e| e.trees.len()).sum()
    }

    /// Loads a model file: wrenchflow's own format (`save`) or an XGBoost JSON model
    /// (`Booster.save_model("m.json")`), told apart by their top-level keys.
    pub fn load(path: &Path) -> Result<GbtModel, String> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| format!("{name}: {e}"))?;
        Self::from_json_str(&name, &text)
    }

    pub fn from_json_str(name: &str, text: &str) -> Result<GbtModel, String> {
        let v: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("{name}: not JSON: {e}"))?;
        if v.get("learner").is_some() {
            return super::xgboost::from_value(&v).map_err(|e| format!("{name}: {e}"));
        }
        let file: FileModel = serde_json::from_value(v).map_err(|e| format!("{name}: {e}"))?;
        file.into_model().map_err(|e| format!("{name}: {e}"))
    }

    /// Writes wrenchflow's format: JSON, thresholds and weights in full precision.
    pub fn save(&self, path: &Path) -> Result<(), String> {
        let file = FileModel::from_model(self);
        let text = serde_json::to_string(&file).map_err(|e| format!("{}: {e}", path.display()))?;
        std::fs::write(path, text).map_err(|e| format!("{}: {e}", path.display()))
    }
}

pub const FORMAT: &str = "wrenchflow-gbt";
pub const VERSION: u32 = 1;

/// Floats of a model file as decimal strings in Rust's shortest round-trip form: serde_json
/// (without its `float_roundtrip` feature, which would rebuild every crate using it)
/// may parse a number 1 ulp off, and a threshold 1 ulp off moves inputs across a split.
/// Plain JSON numbers are accepted on load too.
mod exact {
    use serde::{Deserialize, Deserializer, Serializer};

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Num {
        S(String),
        N(f64),
    }
    fn parse<E: serde::de::Error>(n: Num) -> Result<f64, E> {
        match n {
            Num::N(v) => Ok(v),
            Num::S(s) => s.parse::<f64>().map_err(|_| E::custom(format!("{s:?} is not a number"))),
        }
    }
    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format!("{v:?}"))
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        parse(Num::deserialize(d)?)
    }
    pub mod vec {
        use super::*;
        use serde::ser::SerializeSeq;
        pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
            let mut seq = s.serialize_seq(Some(v.len()))?;
            for x in v {
                seq.serialize_element(&format!("{x:?}"))?;
            }
            seq.end()
        }
        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
            Vec::<Num>::deserialize(d)?.into_iter().map(parse).collect()
        }
    }
}

#[derive(Serialize, Deserialize)]
struct FileTree {
    split_feature: Vec<i64>,
    /// Threshold of a split node, weight of a leaf.
    #[serde(with = "exact::vec")]
    value: Vec<f64>,
    left: Vec<i64>,
    right: Vec<i64>,
    default_left: Vec<bool>,
}

#[derive(Serialize, Deserialize)]
struct FileEnsemble {
    #[serde(with = "exact")]
    base_score: f64,
    #[serde(default)]
    precision: Precision,
    trees: Vec<FileTree>,
}

#[derive(Serialize, Deserialize)]
struct FileModel {
    format: String,
    version: u32,
    target: Target,
    n_inputs: usize,
    #[serde(default)]
    meta: serde_json::Value,
    outputs: Vec<FileEnsemble>,
}

impl FileModel {
    fn from_model(m: &GbtModel) -> FileModel {
        let outputs = m
            .outputs
            .iter()
            .map(|e| FileEnsemble {
                base_score: e.base_score,
                precision: e.precision,
                trees: e
                    .trees
                    .iter()
                    .map(|t| FileTree {
                        split_feature: t.nodes.iter().map(|n| if n.feature == LEAF { -1 } else { n.feature as i64 }).collect(),
                        value: t.nodes.iter().map(|n| n.value).collect(),
                        left: t.nodes.iter().map(|n| if n.feature == LEAF { -1 } else { n.left as i64 }).collect(),
                        right: t.nodes.iter().map(|n| if n.feature == LEAF { -1 } else { n.left as i64 + 1 }).collect(),
                        default_left: t.nodes.iter().map(|n| n.default_left).collect(),
                    })
                    .collect(),
            })
            .collect();
        FileModel { format: FORMAT.into(), version: VERSION, target: m.target, n_inputs: m.n_inputs, meta: m.meta.clone(), outputs }
    }

    fn into_model(self) -> Result<GbtModel, String> {
        if self.format != FORMAT {
            return Err(format!("format: {:?}, expected {FORMAT:?}", self.format));
        }
        if self.version != VERSION {
            return Err(format!("version: {}, this build reads {VERSION}", self.version));
        }
        if self.n_inputs == 0 {
            return Err("n_inputs: 0".into());
        }
        if self.outputs.is_empty() {
            return Err("outputs: empty".into());
        }
        let mut outputs = Vec::with_capacity(self.outputs.len());
        for (o, e) in self.outputs.into_iter().enumerate() {
            if !e.base_score.is_finite() {
                return Err(format!("outputs[{o}].base_score is not finite"));
            }
            let mut trees = Vec::with_capacity(e.trees.len());
            for (k, t) in e.trees.iter().enumerate() {
                let what = format!("outputs[{o}].trees[{k}]");
                // A split node's threshold and its leaf flag share `value`/`split_feature`:
                // −1 marks a leaf in both child arrays.
                let split: Vec<i64> = t.split_feature.iter().zip(&t.left).map(|(&f, &l)| if l < 0 { 0 } else { f }).collect();
                trees.push(Tree::from_arrays(&what, self.n_inputs, &split, &t.value, &t.left, &t.right, &t.default_left)?);
            }
            outputs.push(Ensemble { base_score: e.base_score, trees, precision: e.precision });
        }
        Ok(GbtModel { n_inputs: self.n_inputs, outputs, target: self.target, meta: self.meta })
    }
}

/// Fit statistics of one output on a set of rows.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Fit {
    pub rows: usize,
    pub rmse: f64,
    /// Pearson correlation of prediction and target (paper 003, eq. 7).
    pub r: f64,
    /// RMSE of the target itself about zero: the error with no model at all (for a
    /// residual: the rigid body's own error).
    pub rms_target: f64,
}

impl Fit {
    pub fn of(pred: &[f64], target: &[f64]) -> Fit {
        let m = pred.len().min(target.len());
        if m == 0 {
            return Fit { rows: 0, rmse: f64::NAN, r: f64::NAN, rms_target: f64::NAN };
        }
        let mf = m as f64;
        let (mut se, mut st) = (0.0, 0.0);
        let (mp, mt) = (pred[..m].iter().sum::<f64>() / mf, target[..m].iter().sum::<f64>() / mf);
        let (mut cov, mut vp, mut vt) = (0.0, 0.0, 0.0);
        for k in 0..m {
            let (p, t) = (pred[k], target[k]);
            se += (p - t) * (p - t);
            st += t * t;
            cov += (p - mp) * (t - mt);
            vp += (p - mp) * (p - mp);
            vt += (t - mt) * (t - mt);
        }
        let r = if vp > 0.0 && vt > 0.0 { cov / (vp * vt).sqrt() } else { f64::NAN };
        Fit { rows: m, rmse: (se / mf).sqrt(), r, rms_target: (st / mf).sqrt() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The arrays walked as given (two child indices per node), to check the relayout.
    fn walk(f: &[i64], v: &[f64], l: &[i64], r: &[i64], dl: &[bool], x: &[f64]) -> f64 {
        let mut i = 0usize;
        while l[i] >= 0 {
            let xv = x[f[i] as usize];
            let go_left = if xv.is_nan() { dl[i] } else { xv < v[i] };
            i = if go_left { l[i] } else { r[i] } as usize;
        }
        v[i]
    }

    #[test]
    fn imported_trees_in_any_order_are_laid_out_with_adjacent_children() {
        // Node 0 splits to 3 (left) and 1 (right); node 1 to 5 and 2; node 4 is unreachable.
        let f = [0, 1, -1, -1, -1, -1];
        let v = [0.5, -1.0, 10.0, 20.0, 99.0, 30.0];
        let l = [3, 5, -1, -1, -1, -1];
        let r = [1, 2, -1, -1, -1, -1];
        let dl = [true, false, false, false, false, false];
        let t = Tree::from_arrays("t", 2, &f, &v, &l, &r, &dl).unwrap();
        assert_eq!(t.n_nodes(), 5, "the unreachable node is dropped");
        assert_eq!(std::mem::size_of::<Node>(), 16);
        for x in [[0.0, 0.0], [1.0, -2.0], [1.0, 0.0], [f64::NAN, 5.0], [2.0, f64::NAN], [0.5, -1.0]] {
            assert_eq!(t.predict(&x), walk(&f, &v, &l, &r, &dl, &x), "x = {x:?}");
            assert_eq!(t.predict_f32(&x), walk(&f, &v, &l, &r, &dl, &x) as f32, "x = {x:?}");
        }
        // A node with two parents is not a tree.
        let l2 = [1, 3, 3, -1, -1, -1];
        let r2 = [2, 4, 5, -1, -1, -1];
        let f2 = [0, 0, 0, -1, -1, -1];
        let err = Tree::from_arrays("t", 2, &f2, &v, &l2, &r2, &dl).unwrap_err();
        assert!(err.contains("child of two nodes"), "{err}");
    }
}
