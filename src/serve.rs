//! `hec memory-server`: the episodic memory as its own process, serving `hec.v1.Memory`
//! (with health and reflection) over gRPC until Ctrl-C or SIGTERM.

use crate::embedded::{bootstrap_factory, memory_service_config};
use anyhow::{Context, Result};
use hec_core::config::Config;
use hec_core::env;
use std::net::SocketAddr;

/// Runs the memory server for `cfg` on `listen`.
pub fn memory_server(cfg: &Config, listen: SocketAddr) -> Result<()> {
    cfg.validate()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("building the runtime")?;
    rt.block_on(async {
        let environment = env::make(&cfg.env.name, &cfg.env.four_rooms, 0)
            .with_context(|| format!("unknown environment `{}`", cfg.env.name))?;
        let spec = environment.spec();
        let (handle, _task) = hec_memory::spawn(memory_service_config(cfg, &spec), bootstrap_factory(cfg, &spec))?;
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .with_context(|| format!("binding {listen}"))?;
        tracing::info!(addr = %listener.local_addr()?, capacity = cfg.train.memory_capacity, "memory server listening");
        hec_memory::grpc::serve(handle, listener, shutdown_signal()).await?;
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
