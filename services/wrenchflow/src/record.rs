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
    /// Start a new file once the current one holds this many bytes (0: one file). The
    /// MCAP writer keeps an index entry per chunk until the file is finished, so one
    /// endless file is memory that grows with the recording.
    pub split_bytes: u64,
}

#[derive(Debug, Default, Clone)]
pub struct RecordReport {
    pub messages: u64,
    pub skipped_unknown_key: u64,
    /// The files written, in order.
    pub files: Vec<PathBuf>,
}

/// The file of part `k` of a recording split by size: `{stem}_{k:04}.mcap` beside `base`.
pub fn part_file(base: &std::path::Path, k: usize) -> PathBuf {
    let stem = base.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "recording".into());
    base.with_file_name(format!("{stem}_{k:04}.mcap"))
}

/// The parts of a recording split by size, in order (the ones that exist, from part 0 on
/// without a hole); empty when it was not split.
pub fn parts(base: &std::path::Path) -> Vec<PathBuf> {
    (0..).map(|k| part_file(base, k)).take_while(|p| p.exists()).collect()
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
    let options = RecorderOptions { flush_interval: config.flush_interval, ..RecorderOptions::default() };
    let split = config.split_bytes > 0;
    let mut file = if split { part_file(&config.output, 0) } else { config.output.clone() };
    let open = |file: &std::path::Path| Recorder::create(file, options.clone()).map_err(|e| anyhow::anyhow!("{e}"));
    let mut recorder = open(&file)?;
    let mut report = RecordReport { files: vec![file.clone()], ..Default::default() };
    let mut chunks = 0;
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
    tracing::info!(key = %key, output = %file.display(), "recording");
    let deadline = config.duration.map(|d| tokio::time::Instant::now() + d);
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
        recorder.write(key, schema, log_time, publish_time, &sample.payload().to_bytes()).map_err(|e| anyhow::anyhow!("{e}"))?;
        report.messages += 1;
        // The size is looked at once per chunk closed, when the file grew.
        if split && recorder.stats().chunks != chunks {
            chunks = recorder.stats().chunks;
            let size = std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0);
            if size >= config.split_bytes {
                // Every part is a whole MCAP file with its own schemas and channels. The
                // finished part's memory (its compressor, its index) is freed before the
                // next part's is taken, so the heap is reused rather than grown: with the
                // two alive at once the 4 kHz soak saw the recorder's RSS step up by
                // 0.2–0.6 MB at most part changes, and keep it.
                let next = part_file(&config.output, report.files.len());
                recorder.finish().map_err(|e| anyhow::anyhow!("{e}"))?;
                recorder = open(&next)?;
                tracing::info!(finished = %file.display(), bytes = size, next = %next.display(), "recording goes on in the next part");
                (file, chunks) = (next.clone(), 0);
                report.files.push(next);
            }
        }
    }
    recorder.finish().map_err(|e| anyhow::anyhow!("{e}"))?;
    tracing::info!(messages = report.messages, files = report.files.len(), "recording finished");
    Ok(report)
}
