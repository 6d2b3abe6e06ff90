//! `wrenchflow train`: fits learned models off the hot path. `train svr` is papers/000's
//! SVR-PSO estimator (`wrenchflow_offline::learn::svr_train`).

use std::path::PathBuf;

use wrenchflow_bus::RobotArgs;
use wrenchflow_offline::learn::metrics::{format_row, header};
use wrenchflow_offline::learn::svr_train::{self, Recording, TrainOptions, TrainReport};

use wrenchflow_core::stage::{DynamicsArgs, FilterArgs, RateArgs};

use crate::estimate::open_replay;

#[derive(clap::Subcommand, Debug)]
pub enum Train {
    /// Per-joint ε-SVR (RBF kernel) on (position error, previous position error,
    /// velocity) → τ_ext, (C, γ) tuned by particle swarm; from recordings with
    /// q_target_* and a tau_ext_* truth.
    Svr(Box<SvrTrainArgs>),
    /// Gradient-boosted trees per joint on (q, q̇) → τ, or on the rigid body's residual
    /// (paper 003): the dynamics model `--dynamics gbt | rnea+gbt --gbt-model MODEL`.
    Gbt(Box<crate::train_gbt::TrainGbtArgs>),
}

#[derive(clap::Args, Debug)]
pub struct SvrTrainArgs {
    #[command(flatten)]
    pub robot: RobotArgs,
    /// Training recordings (CSV or MCAP with q_target_* and tau_ext_*).
    #[arg(long, num_args = 1.., required = true)]
    pub input: Vec<PathBuf>,
    /// Test recordings [default: the last --test-fraction of every input].
    #[arg(long, num_args = 1..)]
    pub test: Vec<PathBuf>,
    /// Output model file (JSON); load it with `--estimator svr --model FILE`.
    #[arg(short = 'o', long)]
    pub output: PathBuf,
    /// Rows the SVR is fitted on per joint, drawn at random from the training part
    /// (bounds the support vectors, hence the cost per step).
    #[arg(long, default_value_t = 1000)]
    pub samples: usize,
    /// Validation rows the swarm's RMSE fitness is measured on.
    #[arg(long, default_value_t = 2000)]
    pub validation_samples: usize,
    /// Share of each input held out at its end for the test row (without --test).
    #[arg(long, default_value_t = 0.3)]
    pub test_fraction: f64,
    /// Swarm size.
    #[arg(long, default_value_t = 30)]
    pub particles: usize,
    /// PSO iterations after the initial evaluation.
    #[arg(long, default_value_t = 10)]
    pub iterations: usize,
    /// Seed of every random choice (same seed, same files: same model).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Each recording's rate [default: its median period], as in `estimate`.
    #[command(flatten)]
    pub rate: RateArgs,
    /// The dynamics stage's filters: give `estimate`/`run` the same, so the velocity input
    /// is computed the same way.
    #[command(flatten)]
    pub filter: FilterArgs,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(cmd: Train) -> anyhow::Result<()> {
    match cmd {
        Train::Svr(args) => train_svr(&args),
        Train::Gbt(args) => crate::train_gbt::run(&args),
    }
}

fn load(robot: &wrenchflow_core::model::Robot, wire: &str, args: &SvrTrainArgs, paths: &[PathBuf]) -> anyhow::Result<Vec<Recording>> {
    let mut out = Vec::new();
    let dynamics = DynamicsArgs { filter: args.filter.clone(), ..Default::default() };
    for p in paths {
        let mut src = open_replay(robot, wire, p)?;
        let rate = args.rate.nominal(&src);
        let mut stage = dynamics.model_stage(robot, rate)?;
        let rec = svr_train::collect(&p.display().to_string(), &mut src, &mut stage).map_err(|e| anyhow::anyhow!(e))?;
        if rec.rejected > 0 {
            eprintln!("{}: {} samples rejected by the dynamics stage (skipped)", p.display(), rec.rejected);
        }
        out.push(rec);
    }
    Ok(out)
}

pub fn train_svr(args: &SvrTrainArgs) -> anyhow::Result<()> {
    let robot = args.robot.load()?;
    let wire = args.robot.wire_name(&robot);
    let train_recs = load(&robot, &wire, args, &args.input)?;
    let test_recs = load(&robot, &wire, args, &args.test)?;
    let opts = TrainOptions {
        samples: args.samples,
        validation_samples: args.validation_samples,
        test_fraction: args.test_fraction,
        particles: args.particles,
        iterations: args.iterations,
        seed: args.seed,
        ..TrainOptions::default()
    };
    let bar = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        let b = indicatif::ProgressBar::new((robot.model.nv * opts.evaluations_per_joint()) as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} SVR fits (PSO) eta {eta}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        b
    };
    let started = std::time::Instant::now();
    let (mut model, report) =
        svr_train::train(&train_recs, &test_recs, &opts, &mut |done, _| bar.set_position(done as u64)).map_err(|e| anyhow::anyhow!(e))?;
    bar.finish_and_clear();
    let cmd: Vec<String> = std::env::args().collect();
    if let Some(t) = model.training.as_object_mut() {
        t.insert("command".into(), serde_json::json!(cmd.join(" ")));
        t.insert("inputs".into(), serde_json::json!(args.input.iter().map(|p| p.display().to_string()).collect::<Vec<_>>()));
        t.insert("tests".into(), serde_json::json!(args.test.iter().map(|p| p.display().to_string()).collect::<Vec<_>>()));
    }
    model.save(&args.output).map_err(|e| anyhow::anyhow!(e))?;
    print_report(&report);
    println!(
        "{} support vectors in all; trained in {:.1} s; wrote {}",
        model.n_support(),
        started.elapsed().as_secs_f64(),
        args.output.display()
    );
    Ok(())
}

pub fn print_report(report: &TrainReport) {
    println!(
        "rows: train {} (SVR fitted on {}, PSO validated on {}), test {}",
        report.train_rows, report.fit_rows, report.validation_rows, report.test_rows
    );
    println!("{:<6} {:>9} {:>8} {:>8} {:>6} {:>10} ", "joint", "C", "gamma", "epsilon", "SVs", "val RMSE");
    for j in &report.joints {
        let note = if j.constant {
            "no load in training: constant"
        } else if !j.converged {
            "SMO stopped at its iteration cap"
        } else {
            ""
        };
        println!("{:<6} {:>9.4} {:>8.4} {:>8.4} {:>6} {:>10.4} {}", j.joint, j.c, j.gamma, j.epsilon, j.n_support, j.validation_rmse, note);
    }
    println!("{}", header());
    for j in &report.joints {
        println!("{}", format_row(&j.joint.to_string(), "train", &j.train));
        println!("{}", format_row(&j.joint.to_string(), "test", &j.test));
    }
    if let Some((joints, r)) = report.load_carrying_r() {
        let list: Vec<String> = joints.iter().map(|j| j.to_string()).collect();
        let weighted = report.variance_weighted_r().map_or("-".into(), |w| format!("{w:.4}"));
        println!(
            "test R over the joints that carry load (τ_ext σ ≥ {} of the largest: {}): {r:.4}; every joint weighted by its τ_ext variance: {weighted}",
            wrenchflow_offline::learn::svr_train::LOAD_SHARE,
            list.join(", ")
        );
    }
}
