//! ε-support-vector regression with an RBF kernel (papers/000, eqs. 2–5), trained by
//! sequential minimal optimisation.
//!
//! The dual (eq. 4 in its ε-SVR form) is solved as LIBSVM does (Fan, Chen & Lin 2005):
//! the 2l variables β = [α; α*] with signs s = [+1; −1], minimise
//! ½ βᵀQβ + pᵀβ with Q_ij = s_i s_j K(x_i, x_j), p = [ε − y; ε + y], subject to
//! sᵀβ = 0 and 0 ≤ β ≤ C. Each SMO step moves one pair chosen by the maximal violating
//! pair for i and the second-order gain for j (WSS2), until the KKT gap is below `tol`.
//! The prediction is f(x) = Σ (α_i − α*_i) K(x, x_i) + b (eq. 5).
//!
//! Choices the paper leaves open (it used MATLAB's `fitrsvm`): the penalty is the plain
//! ε-SVR box C (fitrsvm's BoxConstraint), not eq. 3's ν-form; the data are standardised
//! (z-scores of inputs and output, the "data normalisation" of its Fig. 3) so that C and
//! γ mean the same on any robot; ε defaults to fitrsvm's iqr(y)/13.49 (≈ σ_y/10).

/// RBF kernel exp(−γ |a − b|²).
#[inline]
pub fn rbf(gamma: f64, a: &[f64], b: &[f64]) -> f64 {
    let mut d2 = 0.0;
    for (x, y) in a.iter().zip(b) {
        let d = x - y;
        d2 += d * d;
    }
    (-gamma * d2).exp()
}

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoOptions {
    /// Box constraint C.
    pub c: f64,
    /// RBF width γ (on the standardised inputs).
    pub gamma: f64,
    /// Half-width of the insensitive tube (standardised output units).
    pub epsilon: f64,
    /// KKT gap at which the solver stops (LIBSVM's default 1e-3).
    pub tol: f64,
    /// Iteration cap; reaching it is reported in `SmoResult::converged`.
    pub max_iter: usize,
}

impl SmoOptions {
    pub fn new(c: f64, gamma: f64, epsilon: f64) -> Self {
        SmoOptions { c, gamma, epsilon, tol: 1e-3, max_iter: 2_000_000 }
    }
}

/// A trained RBF expansion in the space the solver saw (no scaling).
#[derive(Debug, Clone, PartialEq)]
pub struct SmoResult {
    pub dim: usize,
    pub gamma: f64,
    /// Support vectors, row-major `n_sv × dim`.
    pub support: Vec<f64>,
    /// α_i − α*_i of each support vector.
    pub coef: Vec<f64>,
    pub bias: f64,
    pub iterations: usize,
    pub converged: bool,
}

impl SmoResult {
    pub fn n_support(&self) -> usize {
        self.coef.len()
    }
    /// f(x) = Σ coef_i K(x, sv_i) + b.
    pub fn predict(&self, x: &[f64]) -> f64 {
        let mut f = self.bias;
        for (k, c) in self.coef.iter().enumerate() {
            f += c * rbf(self.gamma, x, &self.support[k * self.dim..(k + 1) * self.dim]);
        }
        f
    }
}

/// Trains an ε-SVR on `x` (row-major `l × dim`) and `y` by SMO. The l×l kernel matrix is
/// computed once (the training sets here are subsampled to a few thousand rows, so it
/// fits in memory and every iteration is O(l)).
pub fn train_smo(x: &[f64], dim: usize, y: &[f64], o: &SmoOptions) -> Result<SmoResult, String> {
    let l = y.len();
    if dim == 0 || x.len() != l * dim {
        return Err(format!("svr: {} input values for {l} samples of dimension {dim}", x.len()));
    }
    if l < 2 {
        return Err(format!("svr: {l} training samples; at least 2 are needed"));
    }
    for (name, v) in [("C", o.c), ("gamma", o.gamma), ("epsilon", o.epsilon), ("tol", o.tol)] {
        if !v.is_finite() || v < 0.0 || (v == 0.0 && name != "epsilon") {
            return Err(format!("svr: {name} = {v} (must be finite and > 0)"));
        }
    }
    if let Some(i) = x.iter().chain(y).position(|v| !v.is_finite()) {
        return Err(format!("svr: training value {i} is not finite"));
    }
    let mut k = vec![0.0f64; l * l];
    for i in 0..l {
        let xi = &x[i * dim..(i + 1) * dim];
        k[i * l + i] = 1.0;
        for j in 0..i {
            let v = rbf(o.gamma, xi, &x[j * dim..(j + 1) * dim]);
            k[i * l + j] = v;
            k[j * l + i] = v;
        }
    }
    let n2 = 2 * l;
    let sign = |t: usize| if t < l { 1.0 } else { -1.0 };
    let idx = |t: usize| if t < l { t } else { t - l };
    let mut beta = vec![0.0f64; n2];
    // Gradient of ½βᵀQβ + pᵀβ at β = 0 is p.
    let mut g: Vec<f64> = (0..n2).map(|t| if t < l { o.epsilon - y[t] } else { o.epsilon + y[t - l] }).collect();
    let c = o.c;
    let tau = 1e-12;
    let mut iterations = 0;
    let mut converged = false;
    while iterations < o.max_iter {
        // i: maximal −s_t G_t over I_up.
        let (mut gmax, mut i_sel) = (f64::NEG_INFINITY, usize::MAX);
        for t in 0..n2 {
            let up = if t < l { beta[t] < c } else { beta[t] > 0.0 };
            if up {
                let v = -sign(t) * g[t];
                if v > gmax {
                    gmax = v;
                    i_sel = t;
                }
            }
        }
        // j: over I_low, the largest second-order decrease among violating pairs.
        let (mut gmin, mut j_sel, mut best) = (f64::INFINITY, usize::MAX, f64::INFINITY);
        if i_sel != usize::MAX {
            let ii = idx(i_sel);
            let krow = &k[ii * l..(ii + 1) * l];
            for t in 0..n2 {
                let low = if t < l { beta[t] > 0.0 } else { beta[t] < c };
                if !low {
                    continue;
                }
                let v = -sign(t) * g[t];
                if v < gmin {
                    gmin = v;
                }
                let b = gmax - v;
                if b > 0.0 {
                    let tt = idx(t);
                    // a = Q_ii + Q_tt − 2 s_i s_t Q_it = K_ii + K_tt − 2 K_it = 2 − 2 K_it.
                    let a = (2.0 - 2.0 * krow[tt]).max(tau);
                    let obj = -(b * b) / a;
                    if obj <= best {
                        best = obj;
                        j_sel = t;
                    }
                }
            }
        }
        if i_sel == usize::MAX || j_sel == usize::MAX || gmax - gmin < o.tol {
            converged = true;
            break;
        }
        iterations += 1;
        let (i, j) = (i_sel, j_sel);
        let (ii, jj) = (idx(i), idx(j));
        let (si, sj) = (sign(i), sign(j));
        let kij = k[ii * l + jj];
        let (old_bi, old_bj) = (beta[i], beta[j]);
        // Two-variable subproblem (LIBSVM's Solver::Solve update, with Q_ij = s_i s_j K_ij).
        // Q_ii + Q_jj ∓ 2 Q_ij = 2 − 2 K_ij in both cases (Q_ij = s_i s_j K_ij).
        let quad = (2.0 - 2.0 * kij).max(tau);
        if si != sj {
            let delta = (-g[i] - g[j]) / quad;
            let diff = beta[i] - beta[j];
            beta[i] += delta;
            beta[j] += delta;
            if diff > 0.0 {
                if beta[j] < 0.0 {
                    beta[j] = 0.0;
                    beta[i] = diff;
                }
            } else if beta[i] < 0.0 {
                beta[i] = 0.0;
                beta[j] = -diff;
            }
            if diff > 0.0 {
                if beta[i] > c {
                    beta[i] = c;
                    beta[j] = c - diff;
                }
            } else if beta[j] > c {
                beta[j] = c;
                beta[i] = c + diff;
            }
        } else {
            let delta = (g[i] - g[j]) / quad;
            let sum = beta[i] + beta[j];
            beta[i] -= delta;
            beta[j] += delta;
            if sum > c {
                if beta[i] > c {
                    beta[i] = c;
                    beta[j] = sum - c;
                }
            } else if beta[j] < 0.0 {
                beta[j] = 0.0;
                beta[i] = sum;
            }
            if sum > c {
                if beta[j] > c {
                    beta[j] = c;
                    beta[i] = sum - c;
                }
            } else if beta[i] < 0.0 {
                beta[i] = 0.0;
                beta[j] = sum;
            }
        }
        let (dbi, dbj) = (beta[i] - old_bi, beta[j] - old_bj);
        let (ki, kj) = (&k[ii * l..(ii + 1) * l], &k[jj * l..(jj + 1) * l]);
        for t in 0..n2 {
            let (tt, st) = (idx(t), sign(t));
            g[t] += st * (si * ki[tt] * dbi + sj * kj[tt] * dbj);
        }
    }
    // b: average of the free variables' y-gradient (LIBSVM calculate_rho), else the
    // middle of the feasible interval. LIBSVM's f = Σ s β K − ρ, so b = −ρ.
    let (mut ub, mut lb, mut sum_free, mut n_free) = (f64::INFINITY, f64::NEG_INFINITY, 0.0, 0usize);
    for t in 0..n2 {
        let yg = sign(t) * g[t];
        let at_upper = beta[t] >= c;
        let at_lower = beta[t] <= 0.0;
        let st = sign(t);
        if at_upper {
            if st < 0.0 {
                ub = ub.min(yg)
            } else {
                lb = lb.max(yg)
            }
        } else if at_lower {
            if st > 0.0 {
                ub = ub.min(yg)
            } else {
                lb = lb.max(yg)
            }
        } else {
            n_free += 1;
            sum_free += yg;
        }
    }
    let rho = if n_free > 0 { sum_free / n_free as f64 } else { (ub + lb) / 2.0 };
    let mut support = Vec::new();
    let mut coef = Vec::new();
    for i in 0..l {
        let a = beta[i] - beta[i + l];
        if a != 0.0 {
            coef.push(a);
            support.extend_from_slice(&x[i * dim..(i + 1) * dim]);
        }
    }
    Ok(SmoResult { dim, gamma: o.gamma, support, coef, bias: -rho, iterations, converged })
}

/// fitrsvm's default tube: iqr(y) / 13.49, an estimate of a tenth of y's spread robust to
/// the outliers a collision makes. A constant y gives 0, for which a tiny tube stands in.
pub fn default_epsilon(y: &[f64]) -> f64 {
    let mut v: Vec<f64> = y.iter().copied().filter(|v| v.is_finite()).collect();
    if v.len() < 4 {
        return 1e-3;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| {
        let pos = p * (v.len() - 1) as f64;
        let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
        v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
    };
    let e = (q(0.75) - q(0.25)) / 13.49;
    if e > 1e-3 {
        e
    } else {
        1e-3
    }
}

/// Name and version of the model file format.
pub const MODEL_FORMAT: &str = "wrenchflow-svr";
/// Version 2: the second input is the increment e_k − e_{k−1}, not e_{k−1} (version 1).
pub const MODEL_VERSION: u32 = 2;

/// The inputs of every joint's regression, in order: papers/000's three (position error,
/// previous position error, velocity, §2.1), with the previous error carried as the
/// increment e_k − e_{k−1}. The same information (an invertible linear map of the paper's
/// pair), but at 1 kHz e_k and e_{k−1} agree to ~10⁻³ of their range, so after
/// standardisation the pair is one direction and an RBF kernel with γ ≤ 1 cannot see
/// their difference; standardising the increment on its own scale makes it visible.
pub const FEATURES: [&str; 3] = ["position_error", "position_error_increment", "velocity"];

/// One joint's trained regression: the RBF expansion on standardised inputs, and the
/// scaling that maps it back: τ_ext = y_mean + y_std · f((x − x_mean) / x_std).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointModel {
    /// The (C, γ) the swarm chose, and the tube ε, in standardised units.
    pub c: f64,
    pub gamma: f64,
    pub epsilon: f64,
    pub x_mean: Vec<f64>,
    pub x_std: Vec<f64>,
    pub y_mean: f64,
    pub y_std: f64,
    pub bias: f64,
    /// Standardised support vectors, one row of `FEATURES.len()` values each.
    pub support: Vec<Vec<f64>>,
    /// α − α* of each support vector.
    pub coef: Vec<f64>,
}

impl JointModel {
    /// A joint whose training target never varied: a constant, no support vectors.
    pub fn constant(y: f64, dim: usize) -> Self {
        JointModel {
            c: 0.0,
            gamma: 1.0,
            epsilon: 0.0,
            x_mean: vec![0.0; dim],
            x_std: vec![1.0; dim],
            y_mean: y,
            y_std: 1.0,
            bias: 0.0,
            support: Vec::new(),
            coef: Vec::new(),
        }
    }

    /// Prediction in physical units (allocates nothing).
    pub fn predict(&self, x: &[f64]) -> f64 {
        let mut z = [0.0; 8];
        let d = self.x_mean.len().min(8);
        for i in 0..d {
            z[i] = (x[i] - self.x_mean[i]) / self.x_std[i];
        }
        let mut f = self.bias;
        for (sv, c) in self.support.iter().zip(&self.coef) {
            f += c * rbf(self.gamma, &z[..d], sv);
        }
        self.y_mean + self.y_std * f
    }
}

/// A trained `svr` model file: one regression per joint.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SvrModel {
    pub format: String,
    pub version: u32,
    pub features: Vec<String>,
    pub joints: Vec<JointModel>,
    /// How it was trained (command, files, seed, settings, metrics); not read back.
    #[serde(default)]
    pub training: serde_json::Value,
}

impl SvrModel {
    pub fn new(joints: Vec<JointModel>, training: serde_json::Value) -> Self {
        SvrModel {
            format: MODEL_FORMAT.to_string(),
            version: MODEL_VERSION,
            features: FEATURES.iter().map(|s| s.to_string()).collect(),
            joints,
            training,
        }
    }

    pub fn n_joints(&self) -> usize {
        self.joints.len()
    }

    pub fn n_support(&self) -> usize {
        self.joints.iter().map(|j| j.coef.len()).sum()
    }

    /// Reads and validates a model file; errors name the file and the field.
    pub fn load(path: &std::path::Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        Self::from_json(&text).map_err(|e| format!("svr model {}: {e}", path.display()))
    }

    pub fn from_json(text: &str) -> Result<Self, String> {
        let m: SvrModel = serde_json::from_str(text).map_err(|e| e.to_string())?;
        m.validate()?;
        Ok(m)
    }

    pub fn save(&self, path: &std::path::Path) -> Result<(), String> {
        self.validate()?;
        let text = serde_json::to_string_pretty(self).map_err(|e| e.to_string())?;
        std::fs::write(path, text + "\n").map_err(|e| format!("{}: {e}", path.display()))
    }

    /// Every field usable: format, feature list, lengths, finite numbers, γ > 0, σ > 0.
    pub fn validate(&self) -> Result<(), String> {
        if self.format != MODEL_FORMAT {
            return Err(format!("format: {:?}, expected {MODEL_FORMAT:?}", self.format));
        }
        if self.version != MODEL_VERSION {
            return Err(format!("version: {}, this build reads {MODEL_VERSION}", self.version));
        }
        if self.features != FEATURES {
            return Err(format!("features: {:?}, expected {FEATURES:?}", self.features));
        }
        if self.joints.is_empty() {
            return Err("joints: empty".to_string());
        }
        let d = FEATURES.len();
        for (j, m) in self.joints.iter().enumerate() {
            let at = |f: &str| format!("joints[{j}].{f}");
            let finite = |f: &str, v: f64| if v.is_finite() { Ok(()) } else { Err(format!("{}: {v} is not finite", at(f))) };
            for (f, v) in
                [("c", m.c), ("gamma", m.gamma), ("epsilon", m.epsilon), ("y_mean", m.y_mean), ("y_std", m.y_std), ("bias", m.bias)]
            {
                finite(f, v)?;
            }
            if m.gamma <= 0.0 {
                return Err(format!("{}: {} (must be > 0)", at("gamma"), m.gamma));
            }
            if m.y_std <= 0.0 {
                return Err(format!("{}: {} (must be > 0)", at("y_std"), m.y_std));
            }
            for (f, v) in [("x_mean", &m.x_mean), ("x_std", &m.x_std)] {
                if v.len() != d {
                    return Err(format!("{}: {} values, expected {d}", at(f), v.len()));
                }
                if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                    return Err(format!("{}[{i}]: {} is not finite", at(f), v[i]));
                }
            }
            if let Some(i) = m.x_std.iter().position(|&s| s <= 0.0) {
                return Err(format!("{}[{i}]: {} (must be > 0)", at("x_std"), m.x_std[i]));
            }
            if m.coef.len() != m.support.len() {
                return Err(format!("{}: {} values for {} support vectors", at("coef"), m.coef.len(), m.support.len()));
            }
            if let Some(i) = m.coef.iter().position(|x| !x.is_finite()) {
                return Err(format!("{}[{i}]: {} is not finite", at("coef"), m.coef[i]));
            }
            for (k, sv) in m.support.iter().enumerate() {
                if sv.len() != d {
                    return Err(format!("{}[{k}]: {} values, expected {d}", at("support"), sv.len()));
                }
                if let Some(i) = sv.iter().position(|x| !x.is_finite()) {
                    return Err(format!("{}[{k}][{i}]: {} is not finite", at("support"), sv[i]));
                }
            }
        }
        Ok(())
    }
}
