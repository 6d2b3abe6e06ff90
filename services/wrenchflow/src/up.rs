//! `wrenchflow up`: start the graph and keep it up until interrupted.

use std::time::Duration;

use wrenchflow_bus::CancellationToken;

use crate::graph::{GraphSpec, InProcessGraph, ProcessGraph};

pub async fn up(spec: &GraphSpec, in_process: bool, shutdown: CancellationToken) -> anyhow::Result<()> {
    let session = wrenchflow_bus::open_session(&spec.hub_args()).await?;
    let w = &spec.wire_name;
    let mut procs = None;
    let mut tasks = None;
    let mut source_done = false;
    if in_process {
        tasks = Some(InProcessGraph::spawn(spec, &session, &[])?);
        outln!("graph up in this process ({} stages on one Zenoh session)", tasks.as_ref().map_or(0, |t| t.tasks.len()));
    } else {
        let g = ProcessGraph::spawn(spec)?;
        for (name, pid) in g.pids() {
            outln!("  {name:<17} pid {pid}");
        }
        procs = Some(g);
    }
    let hub = spec.hub_endpoint();
    outln!("watch it (Zenoh peer on {hub}):");
    outln!("  wrenchflow record -e {hub} --robot {w} -o run.mcap       # everything, to MCAP (Foxglove opens it)");
    outln!("  keys: wf/{w}/wrench (active), wf/{w}/wrench/<id> (shadows), wf/{w}/safety/state,");
    outln!("        wf/{w}/status/<stage>/<instance> (also answers queries), wf/{w}/alive/**");
    outln!("  reset a protective stop: wrenchflow safety reset -e {hub} --robot-name {w} --reason TEXT");
    outln!("Ctrl-C stops the graph.");
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = tokio::time::sleep(Duration::from_millis(200)) => {}
        }
        if let Some(g) = procs.as_mut() {
            if let Some((name, status)) = g.crashed() {
                anyhow::bail!("stage {name} exited: {status}");
            }
            if !source_done {
                if let Some(status) = g.source_finished() {
                    outln!("source finished ({status}); the graph stays up until Ctrl-C");
                    source_done = true;
                }
            }
        }
        if let Some(t) = tasks.as_ref() {
            if let Some(name) = t.crashed() {
                anyhow::bail!("stage {name} ended");
            }
        }
    }
    if let Some(mut g) = procs {
        g.shutdown();
    }
    drop(tasks);
    Ok(())
}
