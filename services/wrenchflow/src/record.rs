//! `wrenchflow record`: every sample of `wf/{robot}/**` into an MCAP file with the
//! protobuf schemas embedded. Chunks are flushed on a timer, so a `kill -9` loses at most
//! the last unflushed chunk.

use std::path::PathBuf;
use std::time::Duration;

use wrenchflow_bus::CancellationToken;
use wrenchflow_core::keys::{schema_for_key, Keys};
use wrenchflow_core::time::now_ns;
use wrenchflow_offline::recording::{Recorder, RecorderOptions};
use zenoh::Session;

pub struct RecordConfig {
    /// `None`: every robot (`wf/**`).
    pub robot: Option<String>,
    pub output: PathBuf,
    pub flush_interval: Duration,
    /// Stop after this long (None: until interrupted).
    pub duration: Option<Duration>,
    /// Key expressions under `wf/{robot}/` to record (empty: `**`, everything).
    pub keys: Vec<String>,
}

#[derive(Debug, Default, Clone)]
pub struct RecordReport {
    pub messages: u64,
    pub skipped_unknown_key: u64,
}

/// The file to write: `output` itself, or for a directory (an existing one, or a path
/// ending in `/`) a new `{robot}-{unix ms}.mcap` in it, so a restarted recorder never
/// overwrites the last run's file.
pub fn output_file(output: &std::path::Path, robot: Option<&str>) -> anyhow::Result<PathBuf> {
    let dir_like = output.is_dir() || output.as_os_str().to_string_lossy().ends_with('/');
    if !dir_like {
        return Ok(output.to_path_buf());
    }
    std::fs::create_dir_all(output).map_err(|e| anyhow::anyhow!("recording directory {}: {e}", output.display()))?;
    Ok(output.join(format!("{}-{}.mcap", robot.unwrap_or("all"), now_ns() / 1_000_000)))
}

pub async fn record(session: Session, mut config: RecordConfig, shutdown: CancellationToken) -> anyhow::Result<RecordReport> {
    config.output = output_file(&config.output, config.robot.as_deref())?;
    let prefix = match &config.robot {
        Some(r) => format!("wf/{r}/"),
        None => "wf/*/".to_string(),
    };
    let suffixes: Vec<&str> = if config.keys.is_empty() { vec!["**"] } else { config.keys.iter().map(|k| k.as_str()).collect() };
    let mut recorder =
        Recorder::create(&config.output, RecorderOptions { flush_interval: config.flush_interval, ..RecorderOptions::default() })
            .map_err(|e| anyhow::anyhow!("{}: {e}", config.output.display()))?;
    // One subscription per key expression, merged into one stream in arrival order. A full
    // FIFO blocks Zenoh's receive thread (back-pressure): nothing is dropped.
    let keys: Vec<String> = suffixes.iter().map(|s| format!("{prefix}{s}")).collect();
    let rx = wrenchflow_bus::subscribe_all(&session, &keys).await?;
    let key = keys.join(", ");
    // Announced after the subscription exists, so a source waiting for it loses nothing.
    let _token = match &config.robot {
        Some(r) => Some(
            session
                .liveliness()
                .declare_token(Keys::new(r).alive("recorder", "main"))
                .await
                .map_err(|e| anyhow::anyhow!("declaring recorder token: {e}"))?,
        ),
        None => None,
    };
    tracing::info!(key = %key, output = %config.output.display(), "recording");
    let deadline = config.duration.map(|d| tokio::time::Instant::now() + d);
    let mut report = RecordReport::default();
    // Wakes the loop when no sample arrives, so a quiet stream's open chunk is still
    // flushed on time.
    let mut tick = tokio::time::interval(config.flush_interval.max(Duration::from_millis(10)));
    loop {
        let sample = tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = async { match deadline { Some(d) => tokio::time::sleep_until(d).await, None => std::future::pending().await } } => break,
            _ = tick.tick() => { recorder.flush_if_due().map_err(|e| anyhow::anyhow!("{e}"))?; continue; }
            s = rx.recv_async() => s,
        };
        let Ok(sample) = sample else { break };
        let key = sample.key_expr().as_str();
        let Some(schema) = schema_for_key(key) else {
            report.skipped_unknown_key += 1;
            continue;
        };
        let log_time = now_ns();
        let publish_time = sample
            .timestamp()
            .map(|t| t.get_time().to_system_time().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(log_time))
            .unwrap_or(log_time);
        recorder
            .write(key, schema, log_time, publish_time, &sample.payload().to_bytes())
            .map_err(|e| anyhow::anyhow!("{}: {e}", config.output.display()))?;
        report.messages += 1;
    }
    recorder.finish().map_err(|e| anyhow::anyhow!("{}: {e}", config.output.display()))?;
    tracing::info!(messages = report.messages, "recording finished");
    Ok(report)
}
