//! `hec memory-server`: the episodic memory as its own process, serving `hec.v1.Memory`
//! (with health and reflection) over gRPC until Ctrl-C or SIGTERM.

use crate::embedded::{bootstrap_factory, memory_service_config};
use anyhow::{Context, Result};
use hec_core::config::Config;
use std::net::SocketAddr;

/// Runs the memory server for `cfg` on `listen`.
/// With `shm_namespace` (a namespace and a number of clients), chunks are also taken over
/// iceoryx2 shared memory in that namespace, from up to that many actor senders.
/// With a data directory in `persist`, the memory is recovered from it first and every
/// acknowledgement is durable; `security` sets tokens, TLS and limits.
pub fn memory_server(
    cfg: &Config,
    listen: SocketAddr,
    metrics: Option<SocketAddr>,
    shm_namespace: Option<(&str, usize)>,
    security: &crate::security::SecurityArgs,
    persist: &crate::security::PersistArgs,
) -> Result<()> {
    cfg.validate()?;
    let server_security = security.server()?;
    let persist = persist.config()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("building the runtime")?;
    rt.block_on(async {
        let spec = crate::env_spec(cfg)?;
        let service = memory_service_config(cfg, &spec);
        let (handle, task) = match persist {
            None => hec_memory::spawn(service, bootstrap_factory(cfg, &spec))?,
            Some(p) => {
                let dir = p.dir.clone();
                let (h, t, report) = hec_memory::spawn_persistent(service, bootstrap_factory(cfg, &spec), p)
                    .with_context(|| format!("recovering the memory in {}", dir.display()))?;
                tracing::info!(
                    dir = %dir.display(),
                    snapshot = ?report.snapshot,
                    from_snapshot = report.from_snapshot,
                    replayed_chunks = report.replayed_chunks,
                    replayed_transitions = report.replayed_transitions,
                    torn_tail_bytes = report.torn_tail_bytes,
                    "memory recovered"
                );
                for c in &report.corrupt {
                    tracing::error!(problem = %c, "damaged file found in the data directory (set aside as *.corrupt)");
                }
                (h, t)
            }
        };
        let shm = match shm_namespace {
            Some((ns, clients)) => Some(
                hec_memory::shm::serve(handle.clone(), ns, clients, tokio::runtime::Handle::current())
                    .context("serving chunks over shared memory")?,
            ),
            None => None,
        };
        if let Some(addr) = metrics {
            let h = handle.clone();
            let shm_counters = shm.as_ref().map(|f| f.counters.clone());
            let map = hec_core::env::place_map(&cfg.env).map(std::sync::Arc::new);
            // The dashboard on `/`, its JSON on `/api/status`, the metrics on `/metrics`.
            crate::metrics::serve_routes(addr, move |path| {
                let (h, c, map) = (h.clone(), shm_counters.clone(), map.clone());
                async move {
                    crate::dashboard::route(
                        path,
                        || crate::dashboard::memory_status(&h, map),
                        || render(&h, c.as_deref()),
                    )
                    .await
                }
            })
            .await
            .with_context(|| format!("binding metrics on {addr}"))?;
        }
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .with_context(|| format!("binding {listen}"))?;
        tracing::info!(addr = %listener.local_addr()?, capacity = cfg.train.memory_capacity, "memory server listening");
        // Graceful shutdown waits for open calls; an insert the rate limiter holds back (no
        // learner sampling any more) would wait for ever, so it gets two seconds.
        let (signalled_tx, signalled) = tokio::sync::oneshot::channel::<()>();
        let server = hec_memory::grpc::serve_secure(handle.clone(), listener, server_security, async move {
            shutdown_signal().await;
            let _ = signalled_tx.send(());
        });
        tokio::select! {
            r = server => r?,
            _ = async {
                if signalled.await.is_ok() {
                    tokio::time::sleep(std::time::Duration::from_secs(2)).await;
                } else {
                    std::future::pending::<()>().await;
                }
            } => tracing::warn!("calls still open after two seconds; stopping anyway"),
        }
        if let Some(shm) = shm {
            shm.stop()?;
        }
        // The final snapshot: a restart then has no log to replay.
        if let Err(e) = handle.shutdown().await {
            tracing::error!(error = %e, "final snapshot failed; the log still holds every chunk");
        }
        let _ = task.await;
        tracing::info!("memory server stopped");
        anyhow::Ok(())
    })
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}

/// The memory's metrics page.
async fn render(
    h: &hec_memory::MemoryHandle,
    shm: Option<&hec_memory::shm::ShmCounters>,
) -> String {
    use crate::metrics::{counter, gauge};
    let mut out = String::new();
    let Ok(s) = h.stats().await else {
        return out;
    };
    gauge(
        &mut out,
        "hec_memory_size",
        "Stored transitions.",
        s.size as f64,
    );
    gauge(
        &mut out,
        "hec_memory_capacity",
        "Capacity in transitions.",
        s.capacity as f64,
    );
    gauge(
        &mut out,
        "hec_memory_trajectories",
        "Stored trajectories.",
        s.trajectories as f64,
    );
    counter(
        &mut out,
        "hec_memory_inserts_total",
        "Transitions inserted.",
        s.inserted as f64,
    );
    counter(
        &mut out,
        "hec_memory_samples_total",
        "Sampled batches served.",
        s.samples as f64,
    );
    counter(
        &mut out,
        "hec_memory_replans_total",
        "Full re-plans.",
        s.replans as f64,
    );
    gauge(
        &mut out,
        "hec_memory_replan_seconds",
        "Duration of the last re-plan.",
        s.replan_seconds,
    );
    counter(
        &mut out,
        "hec_memory_replan_seconds_total",
        "Seconds the memory spent re-planning, all re-plans together.",
        s.replan_seconds_total,
    );
    counter(
        &mut out,
        "hec_memory_insert_seconds_total",
        "Seconds the memory spent storing chunks (checks, bootstraps of new states, the trajectory's re-plan).",
        s.insert_seconds_total,
    );
    gauge(
        &mut out,
        "hec_memory_replan_version",
        "Target version of the last re-plan.",
        s.replan_version as f64,
    );
    counter(
        &mut out,
        "hec_memory_snapshots_total",
        "Snapshots of the table begun (with --data-dir).",
        s.snapshots as f64,
    );
    gauge(
        &mut out,
        "hec_memory_log_generation",
        "Generation of the log of acknowledged chunks (with --data-dir).",
        s.log_generation as f64,
    );
    gauge(
        &mut out,
        "hec_memory_waiting_inserts",
        "Inserts the rate limiter holds back now (the learner is behind or not sampling).",
        s.waiting_inserts as f64,
    );
    counter(
        &mut out,
        "hec_memory_duplicates_total",
        "Resent chunks already stored, acknowledged without storing them again.",
        s.duplicates as f64,
    );
    counter(
        &mut out,
        "hec_memory_inserts_refused_busy_total",
        "Inserts refused with RESOURCE_EXHAUSTED because too many were waiting.",
        s.inserts_refused_busy as f64,
    );
    gauge(
        &mut out,
        "hec_memory_recovery_lost_bytes",
        "Bytes of damaged log records the last recovery skipped (acknowledged chunks lost; --allow-data-loss).",
        s.recovery_lost_bytes as f64,
    );
    gauge(
        &mut out,
        "hec_memory_recovery_unapplied_chunks",
        "Logged chunks the last recovery could not apply (after a lost one; --allow-data-loss).",
        s.recovery_unapplied_chunks as f64,
    );
    gauge(
        &mut out,
        "hec_memory_write_failed",
        "1 when the data directory failed and inserts are refused until a restart.",
        f64::from(u8::from(s.write_failed)),
    );
    crate::metrics::connections(&mut out);
    if let Some(c) = shm {
        use std::sync::atomic::Ordering::Relaxed;
        counter(
            &mut out,
            "hec_memory_shm_requests_total",
            "Chunk requests taken over shared memory.",
            c.requests.load(Relaxed) as f64,
        );
        counter(
            &mut out,
            "hec_memory_shm_stored_total",
            "Chunks over shared memory stored.",
            c.stored.load(Relaxed) as f64,
        );
        counter(
            &mut out,
            "hec_memory_shm_rejected_total",
            "Chunks over shared memory refused.",
            c.rejected.load(Relaxed) as f64,
        );
    }
    out
}
