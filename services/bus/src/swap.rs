//! Client side of the live estimator swap (`wrenchflow swap`, the dashboard's swap
//! button): a query on `wf/{robot}/config/active_estimator` with the target estimator id
//! as UTF-8 payload. The wrench mapper replies `swapped <old> -> <new> at seq <N>` or
//! `already active`, or a reply error with the reason (`refused: <id> is not running …`,
//! `… is not warmed up …`, `… is unhealthy: …`).

use std::time::{Duration, Instant};

use wrenchflow_core::keys::Keys;
use zenoh::Session;

use crate::text;

/// Asks the mapper of `robot` to make estimator `id` active. Ok: the mapper's reply;
/// Err: its refusal, or that no mapper answered within `timeout`.
pub async fn request(session: &Session, robot: &str, id: &str, timeout: Duration) -> Result<String, String> {
    let key = Keys::new(robot).swap();
    let deadline = Instant::now() + timeout;
    // A freshly opened session may not know the mapper's queryable yet: a query that
    // nobody answers ends at once, so ask again until the timeout.
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let replies = session
            .get(key.clone())
            .payload(id.to_string())
            .timeout(left.max(Duration::from_millis(10)))
            .await
            .map_err(|e| format!("querying {key}: {e}"))?;
        if let Ok(reply) = replies.recv_async().await {
            return match reply.result() {
                Ok(sample) => Ok(text(sample.payload())),
                Err(err) => Err(text(err.payload())),
            };
        }
        if Instant::now() + Duration::from_millis(50) >= deadline {
            return Err(format!(
                "no wrench mapper answered on {key} within {:.1} s (is the graph of robot {robot:?} running?)",
                timeout.as_secs_f64()
            ));
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Robot names with a liveliness token `wf/{robot}/alive/**` (sorted, deduplicated).
pub async fn robots(session: &Session, timeout: Duration) -> Result<Vec<String>, String> {
    let deadline = Instant::now() + timeout;
    loop {
        let replies = session
            .liveliness()
            .get("wf/*/alive/**")
            .timeout(deadline.saturating_duration_since(Instant::now()).max(Duration::from_millis(10)))
            .await
            .map_err(|e| format!("querying liveliness wf/*/alive/**: {e}"))?;
        let mut v = Vec::new();
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                if let Some(robot) = s.key_expr().as_str().split('/').nth(1) {
                    v.push(robot.to_string());
                }
            }
        }
        v.sort();
        v.dedup();
        if !v.is_empty() || Instant::now() + Duration::from_millis(50) >= deadline {
            return Ok(v);
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// The one robot running, for commands whose `--robot` may be left out.
pub async fn single_robot(session: &Session, timeout: Duration) -> Result<String, String> {
    let v = robots(session, timeout).await?;
    match v.len() {
        0 => Err("no robot found: no liveliness token wf/*/alive/** (is a graph running and reachable? Without -e or -c the tools look for the local hub tcp/127.0.0.1:17447; give --connect)".into()),
        1 => Ok(v[0].clone()),
        _ => Err(format!("several robots are running ({}): give --robot", v.join(", "))),
    }
}
