//! The one loop shell every stage runs in. `serve` owns what each stage used to write
//! out itself: the status handle and its reporter, the liveliness token's key, and for a
//! [`Step`] stage the whole loop (subscribe → admit → step → stamp → publish). `main`
//! is a stage binary's whole `main`: the Zenoh flags, the robot flags and the stage's own
//! `Args`, parsed by one clap definition.

use std::future::Future;
use std::time::{Duration, Instant};

use clap::{CommandFactory, FromArgMatches, Parser};
use wrenchflow_core::keys::Keys;
use wrenchflow_core::msg::{Headed, Header};
use wrenchflow_core::stage::{RobotArgs, Stage, StageContext, Step};
use wrenchflow_core::time::now_ns;
use zenoh::Session;

use crate::{open_session, subscribe, Admitted, CancellationToken, Inbox, Pub, Qos, StatusHandle, StatusReporter, ZenohArgs};

/// How often every stage publishes its status.
pub const STATUS_PERIOD: Duration = Duration::from_millis(500);

/// What a running stage has of the bus: the session, its robot's keys, its status.
pub struct Node {
    pub session: Session,
    pub keys: Keys,
    pub status: StatusHandle,
    pub stage: &'static str,
    pub instance: String,
}

impl Node {
    /// Declares `wf/{robot}/alive/{stage}/{instance}`. A stage calls it once its
    /// subscriptions exist: the token is the graph's signal that the stage is ready (the
    /// drive bridge waits for it), and its loss how the safety monitor sees a lost stage.
    pub async fn alive(&self) -> anyhow::Result<zenoh::liveliness::LivelinessToken> {
        crate::declare_alive(&self.session, &self.keys, self.stage, &self.instance).await
    }

    /// Stamps this stage's pass into a header's trace.
    pub fn stamp(&self, header: &mut Header, received_ns: u64) {
        header.push_stamp(self.stage, &self.instance, received_ns, now_ns());
    }
}

/// A stage's loop on the bus. Every [`Step`] stage has it already; the stages with
/// several streams (drive bridge, wrench mapper, safety monitor, force controller)
/// write theirs.
pub trait Service: Stage {
    fn run(self, node: Node, shutdown: CancellationToken) -> impl Future<Output = anyhow::Result<()>> + Send;
}

impl<S: Step> Service for S
where
    S::In: Send,
    S::Out: Send,
{
    async fn run(mut self, node: Node, shutdown: CancellationToken) -> anyhow::Result<()> {
        let mut out = Pub::declare(&node.session, self.output_key(&node.keys), Qos::Data).await?;
        let sub = subscribe(&node.session, self.input_key(&node.keys)).await?;
        let _token = node.alive().await?;
        let mut inbox = Inbox::new(node.status.clone());
        loop {
            let s = tokio::select! { _ = shutdown.cancelled() => break, s = sub.recv_async() => s };
            let Ok(s) = s else { break };
            let received = now_ns();
            let Ok(Admitted { msg, seq, .. }) = inbox.admit_sample::<S::In>(&s, received) else { continue };
            let started = Instant::now();
            let mut o = match self.step(msg) {
                Ok(o) => o,
                Err(r) => {
                    node.status.reject(r.cause, format!("{} seq {seq}: {r}", s.key_expr()));
                    continue;
                }
            };
            node.status.step_cost(started.elapsed().as_secs_f64());
            if let Some(h) = o.header_mut() {
                node.stamp(h, received);
            }
            out.put(&o).await?;
            node.status.sample_out();
        }
        Ok(())
    }
}

/// Runs a built stage on `session` until it ends or `shutdown`.
pub async fn serve<S: Service>(session: Session, stage: S, ctx: &StageContext, shutdown: CancellationToken) -> anyhow::Result<()> {
    let keys = ctx.keys();
    if S::UNIQUE {
        crate::refuse_second_instance(&session, &keys, S::NAME).await?;
    }
    let instance = stage.instance().to_string();
    let status = StatusHandle::new(&ctx.name, S::NAME, &instance);
    status.set_detail(stage.detail());
    let reporter =
        StatusReporter::spawn(&session, keys.status(S::NAME, &instance), status.clone(), STATUS_PERIOD, shutdown.clone()).await?;
    let node = Node { session, keys, status, stage: S::NAME, instance };
    let result = stage.run(node, shutdown).await;
    reporter.abort();
    result
}

/// Every stage binary's command line: Zenoh's flags, the robot's and the stage's own.
#[derive(Parser, Debug)]
pub struct StageCli<A: clap::Args> {
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    #[command(flatten)]
    pub robot: RobotArgs,
    #[command(flatten)]
    pub stage: A,
}

impl<A: clap::Args> StageCli<A> {
    /// Parses the process' arguments under the stage's name and description.
    pub fn parse_for<S: Stage<Args = A>>() -> Self {
        let cmd = Self::command().name(S::NAME).bin_name(S::NAME).about(S::ABOUT);
        let mut matches = cmd.get_matches();
        Self::from_arg_matches_mut(&mut matches).unwrap_or_else(|e| e.exit())
    }
}

/// The whole `main` of a stage binary.
pub fn main<S: Service>() -> std::process::ExitCode {
    crate::init_tracing();
    let cli = StageCli::<S::Args>::parse_for::<S>();
    crate::exit_code(run_main::<S>(cli))
}

fn run_main<S: Service>(cli: StageCli<S::Args>) -> anyhow::Result<()> {
    let ctx = StageContext::from_args(&cli.robot)?;
    let stage = S::build(&cli.stage, &ctx).map_err(|e| anyhow::anyhow!("{}: {e}", S::NAME))?;
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    rt.block_on(async move {
        let session = open_session(&cli.zenoh).await?;
        let shutdown = CancellationToken::new();
        crate::cancel_on_signal(shutdown.clone());
        let result = serve(session.clone(), stage, &ctx, shutdown).await;
        // Closed here, in order, rather than torn down with the runtime at exit.
        let _ = session.close().await;
        result
    })
}

/// A stage of an in-process graph, on its own thread with its own runtime: stopped by
/// `shutdown`, watched by `is_finished`.
pub type StageThread = std::thread::JoinHandle<anyhow::Result<()>>;

/// Runs a built stage on its own thread on a shared session. Zenoh delivers a local put
/// by calling the subscriber's handler in the publisher's thread, and a full FIFO blocks
/// that thread until the consumer drains it. With every stage a task of one shared
/// runtime, a consumer that had fallen behind (a loaded host) could so block every
/// worker, and then never run again: a deadlock, seen in `tests/graph_replay.rs`. One
/// thread per stage keeps the back-pressure what it is between processes — the publisher
/// waits, the consumer runs.
pub fn spawn_thread<S: Service>(
    session: &Session,
    stage: S,
    ctx: StageContext,
    shutdown: &CancellationToken,
) -> anyhow::Result<StageThread> {
    let (session, shutdown) = (session.clone(), shutdown.clone());
    // Multi-thread with one worker, not current-thread: Zenoh refuses the current-thread
    // scheduler for its blocking calls, and the stages' status reporters run beside them.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name(format!("{}-rt", S::NAME))
        .enable_all()
        .build()
        .map_err(|e| anyhow::anyhow!("{}: starting its runtime: {e}", S::NAME))?;
    std::thread::Builder::new()
        .name(S::NAME.to_string())
        .spawn(move || rt.block_on(serve(session, stage, &ctx, shutdown)))
        .map_err(|e| anyhow::anyhow!("{}: starting its thread: {e}", S::NAME))
}
