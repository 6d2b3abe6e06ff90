//! dynamics: JointState → ModelSample. A shell around `wrenchflow_core::dynamics::ModelStage`.

use std::time::{Duration, Instant};

use wrenchflow_bus::{declare_alive, subscribe, Admitted, CancellationToken, Inbox, Pub, Qos, StatusHandle, StatusReporter};
use wrenchflow_core::dynamics::{DynamicsModel, ModelStage, ModelStageConfig};
use wrenchflow_core::keys::{stage, Keys};
use wrenchflow_core::msg::JointState;
use wrenchflow_core::time::now_ns;
use zenoh::Session;

pub struct DynamicsConfig {
    pub robot: String,
    pub instance: String,
    pub stage: ModelStageConfig,
}

/// Runs the stage until `shutdown`.
pub async fn run(
    session: Session,
    config: DynamicsConfig,
    model: Box<dyn DynamicsModel>,
    shutdown: CancellationToken,
) -> anyhow::Result<()> {
    let keys = Keys::new(&config.robot);
    let mut stage = ModelStage::new(model, config.stage).map_err(|e| anyhow::anyhow!(e))?;
    let status = StatusHandle::new(&config.robot, stage::DYNAMICS, &config.instance);
    status.set_detail(format!("model={} rate={} Hz", stage.model_name(), config.stage.sample_hz));
    let reporter = StatusReporter::spawn(
        &session,
        keys.status(stage::DYNAMICS, &config.instance),
        status.clone(),
        Duration::from_millis(500),
        shutdown.clone(),
    )
    .await?;
    let mut out = Pub::declare(&session, keys.model(), Qos::Data).await?;
    let sub = subscribe(&session, keys.joint_state()).await?;
    let _token = declare_alive(&session, &keys, stage::DYNAMICS, &config.instance).await?;
    let mut inbox = Inbox::new(status.clone());

    loop {
        let s = tokio::select! { _ = shutdown.cancelled() => break, s = sub.recv_async() => s };
        let Ok(s) = s else { break };
        let received = now_ns();
        let Some(Admitted { msg: js, seq, source_time }) = inbox.admit_sample::<JointState>(&s, received) else { continue };
        let key = s.key_expr();
        let t = source_time;
        let started = Instant::now();
        if let Err(e) = stage.step(t, &js.q, &js.qd) {
            status.reject(e.cause(), format!("{key} seq {seq}: {e}"));
            continue;
        }
        status.step_cost(started.elapsed().as_secs_f64());
        let mut ms = stage.to_model_sample(js);
        if let Some(h) = ms.header.as_mut() {
            h.push_stamp(stage::DYNAMICS, &config.instance, received, now_ns());
        }
        out.put(&ms).await?;
        status.sample_out();
    }
    reporter.abort();
    Ok(())
}

/// The dynamics service's own flags.
#[derive(clap::Args, Clone, Debug, PartialEq)]
pub struct DynamicsArgs {
    /// Dynamics model: `rnea` (rigid body from the URDF + the robot's friction), `gbt`
    /// (gradient-boosted trees on (q, q̇), paper 003) or `rnea+gbt` (rigid body + trees
    /// trained on its residual); the learned ones need --gbt-model.
    #[arg(long = "model", default_value = "rnea")]
    pub model: String,
    /// Trees of `gbt` / `rnea+gbt`: `wrenchflow train gbt -o PATH`, or an XGBoost JSON model.
    #[arg(long, value_name = "PATH")]
    pub gbt_model: Option<std::path::PathBuf>,
    /// Nominal joint-state rate, Hz (the filters are designed at it).
    #[arg(long, default_value_t = 1000.0)]
    pub rate: f64,
    /// Low-pass cutoff of the reported velocity, Hz (omit to use it as reported).
    #[arg(long, value_name = "HZ")]
    pub qd_cutoff: Option<f64>,
    /// Low-pass cutoff of the finite-difference acceleration, Hz [default: min(20, rate/25)].
    #[arg(long, value_name = "HZ")]
    pub qdd_cutoff: Option<f64>,
    /// Instance id (status, liveliness).
    #[arg(long, default_value = "main")]
    pub id: String,
}

impl Default for DynamicsArgs {
    fn default() -> Self {
        DynamicsArgs { model: "rnea".into(), gbt_model: None, rate: 1000.0, qd_cutoff: None, qdd_cutoff: None, id: "main".into() }
    }
}

impl DynamicsArgs {
    pub fn stage_config(&self) -> anyhow::Result<ModelStageConfig> {
        if !(self.rate.is_finite() && self.rate > 0.0) {
            anyhow::bail!("--rate must be a positive number of Hz, got {}", self.rate);
        }
        let mut c = ModelStageConfig::for_rate(self.rate);
        c.qd_cutoff_hz = self.qd_cutoff;
        if let Some(fc) = self.qdd_cutoff {
            c.qdd_cutoff_hz = fc;
        }
        Ok(c)
    }

    pub fn build(
        &self,
        robot: &wrenchflow_core::model::Robot,
        wire_name: &str,
    ) -> anyhow::Result<(DynamicsConfig, Box<dyn DynamicsModel>)> {
        let model = build_model_with(&self.model, robot, self.gbt_model.as_deref())?;
        let config = DynamicsConfig { robot: wire_name.to_string(), instance: self.id.clone(), stage: self.stage_config()? };
        Ok((config, model))
    }
}

/// The registry of dynamics models: one line per implementation.
pub fn build_model(name: &str, robot: &wrenchflow_core::model::Robot) -> anyhow::Result<Box<dyn DynamicsModel>> {
    build_model_with(name, robot, None)
}

/// The registry with the model files learned models load.
pub fn build_model_with(
    name: &str,
    robot: &wrenchflow_core::model::Robot,
    gbt_model: Option<&std::path::Path>,
) -> anyhow::Result<Box<dyn DynamicsModel>> {
    use wrenchflow_core::dynamics::{LearnedDynamics, LearnedMode};
    let learned = |mode: LearnedMode| -> anyhow::Result<Box<dyn DynamicsModel>> {
        let path = gbt_model.ok_or_else(|| anyhow::anyhow!("--model {} needs --gbt-model PATH", mode.name()))?;
        Ok(Box::new(LearnedDynamics::load(robot, path, mode).map_err(|e| anyhow::anyhow!(e))?))
    };
    match name {
        "rnea" => Ok(Box::new(wrenchflow_core::dynamics::RigidBodyDynamics::new(robot))),
        "gbt" => learned(LearnedMode::Full),
        "rnea+gbt" => learned(LearnedMode::Residual),
        other => anyhow::bail!("unknown dynamics model {other:?} (known: rnea, gbt, rnea+gbt)"),
    }
}
