//! Import of an XGBoost JSON model (`Booster.save_model("m.json")`, XGBoost ≥ 1.0's
//! schema): a `gbtree` booster with the `reg:squarederror` objective, one output
//! (`num_target` 1) or several with `multi_strategy = "one_output_per_tree"` (each tree's
//! output in `tree_info`) — e.g. one output per joint, paper 003's six models in one file.
//!
//! Each tree is parallel arrays: `split_indices`, `split_conditions` (the threshold of a
//! split, the weight of a leaf), `left_children` / `right_children` (−1 at a leaf),
//! `default_left` (where a missing input goes). XGBoost goes left when `x < threshold`,
//! in `f32`, and sums the leaves in `f32` from `base_score`; the imported ensembles do the
//! same (`Precision::F32`), so they reproduce XGBoost's own predictions.
//! Not supported, and refused with the field that says so: other objectives, `dart` or
//! linear boosters, categorical splits, vector-leaf (multi-output) trees.

use serde_json::Value;

use super::gbt::{Ensemble, GbtModel, Precision, Target, Tree, MAX_INPUTS};

/// Most targets a model file may declare (one per joint in use; far more than any robot).
pub const MAX_TARGETS: usize = 4096;

fn field<'a>(v: &'a Value, path: &str) -> Result<&'a Value, String> {
    let mut cur = v;
    for key in path.split('.') {
        cur = cur.get(key).ok_or_else(|| format!("{path}: missing (no {key:?})"))?;
    }
    Ok(cur)
}

/// XGBoost writes most scalars of the model parameters as strings ("4", "5E-1").
fn number(v: &Value, what: &str) -> Result<f64, String> {
    match v {
        Value::Number(n) => n.as_f64().ok_or_else(|| format!("{what}: {n} is not a number")),
        Value::String(s) => s.trim().parse::<f64>().map_err(|_| format!("{what}: {s:?} is not a number")),
        other => Err(format!("{what}: {other} is not a number")),
    }
}

/// `base_score`: "5E-1" or, for several targets (XGBoost ≥ 3), "[5E-1,2E-1]".
fn base_scores(v: &Value, what: &str) -> Result<Vec<f64>, String> {
    match v {
        Value::String(s) if s.trim_start().starts_with('[') => {
            let inner = s.trim().trim_start_matches('[').trim_end_matches(']');
            inner.split(',').map(|p| p.trim().parse::<f64>().map_err(|_| format!("{what}: {p:?} is not a number"))).collect()
        }
        Value::Array(a) => a.iter().map(|x| number(x, what)).collect(),
        other => Ok(vec![number(other, what)?]),
    }
}

fn array<'a>(v: &'a Value, key: &str, what: &str) -> Result<&'a Vec<Value>, String> {
    v.get(key).and_then(Value::as_array).ok_or_else(|| format!("{what}.{key}: missing or not an array"))
}

fn ints(v: &Value, key: &str, what: &str) -> Result<Vec<i64>, String> {
    array(v, key, what)?
        .iter()
        .enumerate()
        .map(|(i, x)| x.as_i64().ok_or_else(|| format!("{what}.{key}[{i}]: {x} is not an integer")))
        .collect()
}

fn floats(v: &Value, key: &str, what: &str) -> Result<Vec<f64>, String> {
    array(v, key, what)?
        .iter()
        .enumerate()
        .map(|(i, x)| x.as_f64().ok_or_else(|| format!("{what}.{key}[{i}]: {x} is not a number")))
        .collect()
}

/// Reads the model from a parsed XGBoost JSON document. Errors name the field.
pub fn from_value(doc: &Value) -> Result<GbtModel, String> {
    let objective = field(doc, "learner.objective.name")?.as_str().unwrap_or("");
    if objective != "reg:squarederror" {
        return Err(format!("learner.objective.name: {objective:?}, only \"reg:squarederror\" is supported"));
    }
    let booster = field(doc, "learner.gradient_booster.name")?.as_str().unwrap_or("");
    if booster != "gbtree" {
        return Err(format!("learner.gradient_booster.name: {booster:?}, only \"gbtree\" is supported"));
    }
    let mp = field(doc, "learner.learner_model_param")?;
    let n_inputs = number(
        field(mp, "num_feature").map_err(|e| format!("learner.learner_model_param.{e}"))?,
        "learner.learner_model_param.num_feature",
    )?;
    if !(n_inputs >= 1.0 && n_inputs.fract() == 0.0) {
        return Err(format!("learner.learner_model_param.num_feature: {n_inputs}"));
    }
    if n_inputs > MAX_INPUTS as f64 {
        return Err(format!("learner.learner_model_param.num_feature: {n_inputs}, a tree indexes at most {MAX_INPUTS}"));
    }
    let n_inputs = n_inputs as usize;
    let n_targets = match mp.get("num_target") {
        Some(v) => number(v, "learner.learner_model_param.num_target")?.max(1.0),
        None => 1.0,
    };
    // One ensemble is allocated per target before any tree is read.
    if !(n_targets.fract() == 0.0 && n_targets <= MAX_TARGETS as f64) {
        return Err(format!("learner.learner_model_param.num_target: {n_targets}, at most {MAX_TARGETS} targets"));
    }
    let n_targets = n_targets as usize;
    let base = base_scores(
        field(mp, "base_score").map_err(|e| format!("learner.learner_model_param.{e}"))?,
        "learner.learner_model_param.base_score",
    )?;
    let base: Vec<f64> = match base.len() {
        1 => vec![base[0]; n_targets],
        k if k == n_targets => base,
        k => return Err(format!("learner.learner_model_param.base_score: {k} values for {n_targets} targets")),
    };
    if let Some(i) = base.iter().position(|b| !b.is_finite()) {
        return Err(format!("learner.learner_model_param.base_score[{i}] is not finite"));
    }
    let model = field(doc, "learner.gradient_booster.model")?;
    let trees = array(model, "trees", "learner.gradient_booster.model")?;
    let info = match model.get("tree_info") {
        Some(_) => ints(model, "tree_info", "learner.gradient_booster.model")?,
        None => vec![0; trees.len()],
    };
    if info.len() != trees.len() {
        return Err(format!("learner.gradient_booster.model.tree_info has {} entries for {} trees", info.len(), trees.len()));
    }
    let mut outputs: Vec<Ensemble> =
        base.iter().map(|&b| Ensemble { base_score: b, trees: Vec::new(), precision: Precision::F32 }).collect();
    for (k, t) in trees.iter().enumerate() {
        let what = format!("learner.gradient_booster.model.trees[{k}]");
        if let Some(p) = t.get("tree_param") {
            if let Some(s) = p.get("size_leaf_vector") {
                let s = number(s, &format!("{what}.tree_param.size_leaf_vector"))?;
                if s > 1.0 {
                    return Err(format!("{what}.tree_param.size_leaf_vector = {s}: vector-leaf trees are not supported"));
                }
            }
        }
        if t.get("split_type").is_some() {
            let st = ints(t, "split_type", &what)?;
            if let Some(i) = st.iter().position(|&s| s != 0) {
                return Err(format!("{what}.split_type[{i}] = {}: categorical splits are not supported", st[i]));
            }
        }
        let split = ints(t, "split_indices", &what)?;
        let cond = floats(t, "split_conditions", &what)?;
        let left = ints(t, "left_children", &what)?;
        let right = ints(t, "right_children", &what)?;
        // default_left: 0/1 integers (XGBoost ≥ 1.6) or booleans (older).
        let dl: Vec<bool> = array(t, "default_left", &what)?
            .iter()
            .enumerate()
            .map(|(i, x)| match x {
                Value::Bool(b) => Ok(*b),
                Value::Number(n) if n.as_i64() == Some(0) || n.as_i64() == Some(1) => Ok(n.as_i64() == Some(1)),
                other => Err(format!("{what}.default_left[{i}]: {other} is neither 0/1 nor a boolean")),
            })
            .collect::<Result<_, _>>()?;
        let tree = Tree::from_arrays(&what, n_inputs, &split, &cond, &left, &right, &dl)?;
        let o = info[k];
        if o < 0 || o as usize >= n_targets {
            return Err(format!("learner.gradient_booster.model.tree_info[{k}] = {o}: the model has {n_targets} targets"));
        }
        outputs[o as usize].trees.push(tree);
    }
    let version = doc.get("version").cloned().unwrap_or(Value::Null);
    Ok(GbtModel {
        n_inputs,
        outputs,
        target: Target::Unspecified,
        meta: serde_json::json!({ "imported_from": "xgboost", "xgboost_version": version }),
    })
}
