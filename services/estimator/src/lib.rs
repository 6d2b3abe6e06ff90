//! estimator: ModelSample → ExternalTorque on `ext_torque/{id}`. Any number of instances
//! run side by side, each with its own `--id`; the wrench mapper picks the active one.

use std::time::{Duration, Instant};

use wrenchflow_bus::{declare_alive, subscribe, Admitted, CancellationToken, Inbox, Pub, Qos, StatusHandle, StatusReporter};
use wrenchflow_core::estimator::{self, Estimator, EstimatorOutput, EstimatorParams};
use wrenchflow_core::keys::{stage, Keys};
use wrenchflow_core::msg::ModelSample;
use wrenchflow_core::time::now_ns;
use zenoh::Session;

pub struct EstimatorConfig {
    pub robot: String,
    /// Instance id: the key `ext_torque/{id}` and the liveliness token.
    pub id: String,
}

/// The estimator's own flags.
#[derive(clap::Args, Clone, Debug, PartialEq)]
pub struct EstimatorArgs {
    /// Algorithm (see `wrenchflow_core::estimator::ALGORITHMS`): direct, momentum, ...
    #[arg(long, default_value = "momentum")]
    pub algo: String,
    /// Instance id (default: the algorithm name).
    #[arg(long)]
    pub id: Option<String>,
    /// Nominal input rate, Hz.
    #[arg(long, default_value_t = 1000.0)]
    pub rate: f64,
    /// momentum: observer gain, 1/s (one value, or one per joint, comma-separated).
    #[arg(long, value_delimiter = ',')]
    pub gain: Vec<f64>,
    /// direct: output low-pass cutoff, Hz [default: min(10, rate/25)].
    #[arg(long)]
    pub cutoff: Option<f64>,
    /// Learned estimators (svr): the trained model file of `wrenchflow train`.
    #[arg(long)]
    pub model: Option<std::path::PathBuf>,
    /// Kalman filters (ckf, akf): the noise calibration of `wrenchflow calibrate`.
    #[arg(long)]
    pub calibration: Option<std::path::PathBuf>,
    /// Dead-zone at rest against static friction, as a fraction of each joint's identified
    /// Coulomb friction (0: off; no effect on a joint without friction), see
    /// `wrenchflow_core::estimator::stiction`.
    #[arg(long, default_value_t = wrenchflow_core::estimator::stiction::DEFAULT_FRACTION)]
    pub stiction_band: f64,
}

impl Default for EstimatorArgs {
    fn default() -> Self {
        EstimatorArgs {
            algo: "momentum".into(),
            id: None,
            rate: 1000.0,
            gain: Vec::new(),
            cutoff: None,
            model: None,
            calibration: None,
            stiction_band: wrenchflow_core::estimator::stiction::DEFAULT_FRACTION,
        }
    }
}

impl EstimatorArgs {
    pub fn params(&self) -> anyhow::Result<EstimatorParams> {
        if !(self.rate.is_finite() && self.rate > 0.0) {
            anyhow::bail!("--rate must be a positive number of Hz, got {}", self.rate);
        }
        let mut p = EstimatorParams::for_rate(self.rate);
        if !self.gain.is_empty() {
            p.gain = self.gain.clone();
        }
        if let Some(c) = self.cutoff {
            p.cutoff_hz = c;
        }
        p.model = self.model.clone();
        p.calibration = self.calibration.clone();
        Ok(p)
    }
    pub fn id(&self) -> String {
        self.id.clone().unwrap_or_else(|| self.algo.clone())
    }
    pub fn build(&self, n: usize) -> anyhow::Result<Box<dyn Estimator>> {
        self.build_with(n, &self.params()?)
    }
    fn build_with(&self, n: usize, p: &EstimatorParams) -> anyhow::Result<Box<dyn Estimator>> {
        estimator::build(&self.algo, n, p).map_err(|e| anyhow::anyhow!("--algo {}: {e}", self.algo))
    }
    /// [`Self::build`] for `robot`, wrapped in the stiction dead-zone of its friction model.
    pub fn build_for(&self, robot: &wrenchflow_core::model::Robot) -> anyhow::Result<Box<dyn Estimator>> {
        let p = EstimatorParams { velocity_timing: robot.config.velocity_timing, ..self.params()? };
        let est = self.build_with(robot.model.nv, &p)?;
        estimator::StictionDeadband::wrap_for(est, robot, self.stiction_band).map_err(|e| anyhow::anyhow!("--stiction-band: {e}"))
    }
}

/// Runs one estimator instance until `shutdown`.
pub async fn run(
    session: Session,
    config: EstimatorConfig,
    mut est: Box<dyn Estimator>,
    shutdown: CancellationToken,
) -> anyhow::Result<()> {
    let keys = Keys::new(&config.robot);
    let n = est.n_joints();
    let status = StatusHandle::new(&config.robot, stage::ESTIMATOR, &config.id);
    status.set_detail(format!("algo={} joints={n}", est.algorithm()));
    let reporter = StatusReporter::spawn(
        &session,
        keys.status(stage::ESTIMATOR, &config.id),
        status.clone(),
        Duration::from_millis(500),
        shutdown.clone(),
    )
    .await?;
    let mut out_pub = Pub::declare(&session, keys.ext_torque(&config.id), Qos::Data).await?;
    let sub = subscribe(&session, keys.model()).await?;
    let _token = declare_alive(&session, &keys, stage::ESTIMATOR, &config.id).await?;
    let mut out = EstimatorOutput::new(n);
    let mut inbox = Inbox::new(status.clone());

    loop {
        let s = tokio::select! { _ = shutdown.cancelled() => break, s = sub.recv_async() => s };
        let Ok(s) = s else { break };
        let received = now_ns();
        let Some(Admitted { msg: ms, seq, .. }) = inbox.admit_sample::<ModelSample>(&s, received) else { continue };
        let key = s.key_expr();
        let started = Instant::now();
        let mut ext = match estimator::step_model_sample(est.as_mut(), &config.id, &ms, &mut out) {
            Ok(e) => e,
            Err(e) => {
                status.reject("bad_input", format!("{key} seq {seq}: {e}"));
                continue;
            }
        };
        status.step_cost(started.elapsed().as_secs_f64());
        if let Some(h) = ext.header.as_mut() {
            h.push_stamp(stage::ESTIMATOR, &config.id, received, now_ns());
        }
        out_pub.put(&ext).await?;
        status.sample_out();
    }
    reporter.abort();
    Ok(())
}
