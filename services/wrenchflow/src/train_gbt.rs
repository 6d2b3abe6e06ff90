//! `wrenchflow train gbt`: gradient-boosted trees per joint on (q, q̇) → τ (paper 003),
//! or on the rigid body's residual (`--residual`, for `--dynamics rnea+gbt`), from
//! free-motion recordings. Each recording is stepped through the same dynamics stage as
//! `estimate` (same rate, same filters), so the trees see at training exactly the inputs
//! and the residual they will see at run time.
//!
//! Train/test: `--test FILE...` holds out whole recordings; without it, the last
//! `--test-fraction` of each input recording (a contiguous block in time, never
//! interleaved with training rows, whose neighbours would leak) is the test set.

use std::path::PathBuf;

use wrenchflow_bus::RobotArgs;
use wrenchflow_core::dynamics::gbt::TrainingSet;
use wrenchflow_core::dynamics::{LearnedMode, ModelStage, RigidBodyDynamics};
use wrenchflow_core::learn::gbt::{self, Dataset, Fit, GbtModel, GbtOptions};

use wrenchflow_core::stage::{FilterArgs, RateArgs};

use crate::estimate::open_replay;

#[derive(clap::Args, Debug, Clone)]
pub struct TrainGbtArgs {
    #[command(flatten)]
    pub robot: RobotArgs,
    /// Free-motion recordings to train on (no contact: the trees learn every torque they see).
    #[arg(long, num_args = 1.., required = true)]
    pub input: Vec<PathBuf>,
    /// Recordings held out whole for the test scores (never trained on).
    #[arg(long, num_args = 1..)]
    pub test: Vec<PathBuf>,
    /// Without --test: the last share of each input recording scored as test.
    #[arg(long, default_value_t = 0.2)]
    pub test_fraction: f64,
    /// Learn measured − rigid-body torque (for `--dynamics rnea+gbt`) instead of the torque (`gbt`).
    #[arg(long)]
    pub residual: bool,
    /// Output model (JSON; load with --gbt-model).
    #[arg(short = 'o', long)]
    pub output: PathBuf,
    /// Boosting rounds per joint.
    #[arg(long, default_value_t = GbtOptions::default().n_trees)]
    pub trees: usize,
    #[arg(long, default_value_t = GbtOptions::default().max_depth)]
    pub depth: usize,
    /// Learning rate (shrinkage, XGBoost's eta).
    #[arg(long, default_value_t = GbtOptions::default().learning_rate)]
    pub eta: f64,
    /// Least samples in a leaf (XGBoost's min_child_weight for the squared loss).
    #[arg(long, default_value_t = GbtOptions::default().min_child_weight)]
    pub min_child: f64,
    /// L2 penalty on the leaf weights.
    #[arg(long, default_value_t = GbtOptions::default().lambda)]
    pub lambda: f64,
    /// Least loss reduction of a split, (N·m)².
    #[arg(long, default_value_t = GbtOptions::default().gamma)]
    pub gamma: f64,
    /// Share of the rows each tree is fitted on.
    #[arg(long, default_value_t = GbtOptions::default().subsample)]
    pub subsample: f64,
    /// Share of the 2n inputs each tree may split on.
    #[arg(long, default_value_t = GbtOptions::default().colsample_bytree)]
    pub colsample: f64,
    /// Histogram bins per input.
    #[arg(long, default_value_t = GbtOptions::default().max_bins)]
    pub bins: usize,
    /// Seed of the row and input subsampling (same seed, same files: the same trees).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Seconds left out at the start of each recording (the q̈ filter's start-up).
    #[arg(long, default_value_t = 0.5)]
    pub skip: f64,
    /// Each recording's rate [default: its median period], as in `estimate`.
    #[command(flatten)]
    pub rate: RateArgs,
    /// The dynamics stage's filters, as in `estimate` (pass the same there).
    #[command(flatten)]
    pub filter: FilterArgs,
}

/// Per-joint fit on the training and test rows.
#[derive(Debug, Clone)]
pub struct JointFit {
    pub joint: usize,
    pub train: Fit,
    pub test: Fit,
}

pub struct TrainOutcome {
    pub model: GbtModel,
    pub fits: Vec<JointFit>,
    pub train_rows: usize,
    pub test_rows: usize,
}

fn collect(
    args: &TrainGbtArgs,
    robot: &wrenchflow_core::model::Robot,
    wire: &str,
    files: &[PathBuf],
    mode: LearnedMode,
    set: &mut TrainingSet,
    first_index: usize,
) -> anyhow::Result<()> {
    for (k, path) in files.iter().enumerate() {
        let mut source = open_replay(robot, wire, path)?;
        let rate = args.rate.nominal(&source);
        let mut stage = ModelStage::new(Box::new(RigidBodyDynamics::new(robot)), args.filter.stage_config(rate)?)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let name = path.display().to_string();
        set.add_recording(first_index + k, &name, &mut source, &mut stage, mode, args.skip).map_err(|e| anyhow::anyhow!(e))?;
    }
    Ok(())
}

/// Trains the model the flags describe and scores it.
pub fn train(args: &TrainGbtArgs) -> anyhow::Result<TrainOutcome> {
    if !(args.test_fraction >= 0.0 && args.test_fraction < 1.0) {
        anyhow::bail!("--test-fraction must be in [0, 1), got {}", args.test_fraction);
    }
    let opts = GbtOptions {
        n_trees: args.trees,
        max_depth: args.depth,
        learning_rate: args.eta,
        min_child_weight: args.min_child,
        lambda: args.lambda,
        gamma: args.gamma,
        subsample: args.subsample,
        colsample_bytree: args.colsample,
        max_bins: args.bins,
        seed: args.seed,
    };
    opts.check().map_err(|e| anyhow::anyhow!(e))?;
    for t in &args.test {
        if args.input.iter().any(|i| i == t) {
            anyhow::bail!("{} is both an --input and a --test recording", t.display());
        }
    }
    let robot = args.robot.load()?;
    let wire = args.robot.wire_name(&robot);
    let n = robot.model.nv;
    let mode = if args.residual { LearnedMode::Residual } else { LearnedMode::Full };
    let mut set = TrainingSet::new(n);
    collect(args, &robot, &wire, &args.input, mode, &mut set, 0)?;
    let n_in = args.input.len();
    collect(args, &robot, &wire, &args.test, mode, &mut set, n_in)?;

    // Split: held-out files, or the tail of each input file.
    let (mut train_rows, mut test_rows) = (Vec::new(), Vec::new());
    if args.test.is_empty() {
        for f in 0..n_in {
            let rows: Vec<usize> = (0..set.len()).filter(|&r| set.file[r] == f).collect();
            let cut = rows.len() - (args.test_fraction * rows.len() as f64).round() as usize;
            train_rows.extend_from_slice(&rows[..cut]);
            test_rows.extend_from_slice(&rows[cut..]);
        }
    } else {
        for r in 0..set.len() {
            if set.file[r] < n_in {
                train_rows.push(r)
            } else {
                test_rows.push(r)
            }
        }
    }
    if train_rows.len() < 2 {
        anyhow::bail!("only {} training rows after skipping the first {} s of each recording", train_rows.len(), args.skip);
    }
    let x_train = set.inputs(&train_rows);
    let x_test = set.inputs(&test_rows);
    let d = 2 * n;
    let mut outputs = Vec::with_capacity(n);
    let mut fits = Vec::with_capacity(n);
    for j in 0..n {
        let y_train = set.target(j, &train_rows);
        let e =
            gbt::train(&Dataset { n_inputs: d, x: &x_train, y: &y_train }, &opts).map_err(|e| anyhow::anyhow!("joint {}: {e}", j + 1))?;
        let p_train: Vec<f64> = x_train.chunks(d).map(|x| e.predict(x)).collect();
        let y_test = set.target(j, &test_rows);
        let p_test: Vec<f64> = x_test.chunks(d).map(|x| e.predict(x)).collect();
        fits.push(JointFit { joint: j + 1, train: Fit::of(&p_train, &y_train), test: Fit::of(&p_test, &y_test) });
        eprintln!("joint {}/{n}: {} trees", j + 1, e.trees.len());
        outputs.push(e);
    }
    let cmd: Vec<String> = std::env::args().collect();
    let meta = serde_json::json!({
        "produced_by": cmd.join(" "),
        "robot": robot.config.name,
        "inputs": (1..=n).map(|i| format!("q_{i}")).chain((1..=n).map(|i| format!("qd_{i}"))).collect::<Vec<_>>(),
        "train_files": args.input.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "test_files": args.test.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "test_fraction": if args.test.is_empty() { Some(args.test_fraction) } else { None },
        "options": opts,
        "fit": fits.iter().map(|f| serde_json::json!({ "joint": f.joint, "train": f.train, "test": f.test })).collect::<Vec<_>>(),
    });
    let model = GbtModel { n_inputs: d, outputs, target: mode.target(), meta };
    Ok(TrainOutcome { model, fits, train_rows: train_rows.len(), test_rows: test_rows.len() })
}

/// The table `train gbt` prints.
pub fn fit_table(o: &TrainOutcome, residual: bool) -> String {
    let mut s = String::new();
    let what = if residual { "residual (measured − rnea)" } else { "torque" };
    s.push_str(&format!("target: {what}; {} train rows, {} test rows\n", o.train_rows, o.test_rows));
    s.push_str(&format!(
        "{:>5} {:>11} {:>11} {:>8} {:>11} {:>11} {:>8}\n",
        "joint", "train RMSE", "train RMS", "train R", "test RMSE", "test RMS", "test R"
    ));
    for f in &o.fits {
        s.push_str(&format!(
            "{:>5} {:>11.4} {:>11.4} {:>8.4} {:>11.4} {:>11.4} {:>8.4}\n",
            f.joint, f.train.rmse, f.train.rms_target, f.train.r, f.test.rmse, f.test.rms_target, f.test.r
        ));
    }
    s.push_str("RMSE: of the trees' prediction, N·m; RMS: of the target itself (the error with no trees");
    s.push_str(if residual { ", i.e. the rigid body's own)\n" } else { ")\n" });
    s
}

pub fn run(args: &TrainGbtArgs) -> anyhow::Result<()> {
    let outcome = train(args)?;
    print!("{}", fit_table(&outcome, args.residual));
    outcome.model.save(&args.output).map_err(|e| anyhow::anyhow!(e))?;
    println!("wrote {} ({} trees)", args.output.display(), outcome.model.n_trees());
    Ok(())
}
