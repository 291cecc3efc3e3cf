//! The distributed mode's processes: `hec learner` (pulls batches from a memory server over
//! gRPC, trains with the same code as the embedded mode, serves `hec.v1.Params`) and
//! `hec actor` (N environments acting with the newest parameters, pushing chunks).

use crate::serve::shutdown_signal;
use anyhow::{bail, Context, Result};
use hec_actor::grpc::{GrpcParams, GrpcSink};
use hec_actor::shm::ShmSink;
use hec_actor::ActorConfig;
use hec_core::agent::{self, ParamSet};
use hec_core::config::Config;
use hec_learner::grpc::{GrpcMemory, ParamsGrpc};
use hec_learner::LoopConfig;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{mpsc, watch};

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("building the runtime")
}

/// The shared-memory switch of the memory server and the learner.
#[derive(clap::Args, Clone, Debug)]
pub struct ShmArgs {
    /// Also serve over iceoryx2 shared memory: the memory server takes chunks
    /// (`hec actor --transport shm`), the learner publishes parameters (`--params shm`).
    #[arg(long)]
    pub shm: bool,
    /// The iceoryx2 namespace the memory server, the learner and the actors share.
    #[arg(long, default_value = "default")]
    pub shm_namespace: String,
    /// Shared-memory clients to size the services for: one per environment loop of every shm
    /// actor (`--envs`); the one past it is refused with an error.
    #[arg(long, default_value_t = hec_proto::shm::MAX_CLIENTS)]
    pub shm_clients: usize,
}

impl ShmArgs {
    /// The namespace and the number of clients, when shared memory is on.
    pub fn namespace(&self) -> Option<(&str, usize)> {
        self.shm
            .then_some((self.shm_namespace.as_str(), self.shm_clients))
    }
}

/// The learner's periodic whole-state checkpoints.
#[derive(clap::Args, Clone, Debug)]
pub struct CheckpointArgs {
    /// Save the whole training state (nets, targets, Adam, step counter, generator) here
    /// every --checkpoint-every-s and at the end, and resume from the newest on start.
    #[arg(long, env = "HEC_CHECKPOINT_DIR")]
    pub checkpoint_dir: Option<PathBuf>,
    /// Seconds between checkpoints.
    #[arg(long, default_value_t = 30.0)]
    pub checkpoint_every_s: f64,
    /// Checkpoints kept.
    #[arg(long, default_value_t = 2)]
    pub keep_checkpoints: usize,
}

impl CheckpointArgs {
    /// The checkpoint settings (none without a directory); a period that is not a positive
    /// number of seconds is refused.
    pub fn config(&self) -> Result<Option<hec_learner::checkpoint::CheckpointConfig>> {
        let Some(dir) = &self.checkpoint_dir else {
            return Ok(None);
        };
        if self.checkpoint_every_s.is_nan() || self.checkpoint_every_s <= 0.0 {
            bail!("--checkpoint-every-s must be positive");
        }
        Ok(Some(hec_learner::checkpoint::CheckpointConfig {
            dir: dir.clone(),
            every: Duration::from_secs_f64(self.checkpoint_every_s),
            keep: self.keep_checkpoints.max(1),
        }))
    }
}

/// `hec learner`'s settings (besides the run's configuration), parsed by clap.
#[derive(clap::Args, Clone, Debug)]
pub struct LearnerOptions {
    /// The memory server.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    pub memory: String,
    /// Address to serve hec.v1.Params on.
    #[arg(long, default_value = "127.0.0.1:50052")]
    pub listen: SocketAddr,
    /// Where the checkpoint goes when the learner stops.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write TensorBoard event files here: every 5 s the parameter version and the updates
    /// per second, and the loop's summary (steps, re-plans, value loss, seconds) at the end.
    #[arg(long, env = "HEC_TENSORBOARD_DIR")]
    pub tensorboard: Option<PathBuf>,
    /// Periodic whole-state checkpoints, resumed from on start.
    #[command(flatten)]
    pub checkpoint: CheckpointArgs,
    /// Serve Prometheus metrics on this address (GET /metrics).
    #[arg(long)]
    pub metrics: Option<SocketAddr>,
    /// Also publish parameters over iceoryx2 shared memory (actors with `--params shm`).
    #[command(flatten)]
    pub shm: ShmArgs,
    /// Sampled replies the memory server streams ahead of the learner (1 to 64): the
    /// learner's next batches are on their way while it updates.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u16).range(1..=64))]
    pub prefetch: u16,
    /// Tokens, TLS and limits.
    #[command(flatten)]
    pub security: crate::security::SecurityArgs,
}

/// Runs the learner against the memory server at `o.memory` and serves parameters on
/// `o.listen` until Ctrl-C or SIGTERM; resumes from and writes checkpoints as `o` says.
pub fn learner(cfg: &Config, o: &LearnerOptions) -> Result<()> {
    let LearnerOptions {
        memory,
        listen,
        out,
        tensorboard,
        checkpoint,
        metrics,
        shm,
        prefetch,
        security,
    } = o.clone();
    let checkpoint = checkpoint.config()?;
    let shm = shm.namespace();
    let memory = memory.as_str();
    cfg.validate()?;
    let server_security = security.server()?;
    let client_security = security.client()?;
    runtime()?.block_on(async {
        let spec = crate::env_spec(cfg)?;
        let mut learner = agent::build_learner(cfg, &spec, cfg.seed)?;
        if let Some(c) = &checkpoint {
            let loaded = hec_learner::checkpoint::load_newest(&c.dir)?;
            for problem in &loaded.corrupt {
                tracing::error!(%problem, "damaged learner checkpoint set aside");
            }
            if let Some((path, state)) = loaded.newest {
                learner.restore(&state).with_context(|| {
                    format!("{} does not fit this learner (another algorithm, environment or net size?)", path.display())
                })?;
                tracing::info!(path = %path.display(), steps = learner.steps(), "learner resumed from its checkpoint");
            }
        }
        let (param_tx, param_rx) = watch::channel(Arc::new(learner.acting_params()));
        let (progress_tx, progress_rx) = watch::channel(hec_learner::Progress {
            steps: learner.steps(),
            version: param_rx.borrow().version,
            ..Default::default()
        });
        // The memory's stats, polled every second for the dashboard, the metrics and the
        // TensorBoard log (the actors' lag needs the memory's newest acting version); not
        // polled when none of them is on.
        let (memory_stats_tx, memory_stats) = watch::channel(None::<hec_proto::v1::StatsReply>);
        if metrics.is_some() || tensorboard.is_some() {
            tokio::spawn(poll_memory_stats(memory.to_string(), client_security.clone(), memory_stats_tx));
        }
        let traffic = Arc::new(hec_learner::grpc::ParamTraffic::default());
        let (figures_tx, figures) = watch::channel(crate::dashboard::ParamFigures::default());
        tokio::spawn(watch_param_traffic(traffic.clone(), figures_tx));
        if let Some(addr) = metrics {
            let (rx, progress, stats) = (param_rx.clone(), progress_rx.clone(), memory_stats.clone());
            crate::metrics::serve_routes(addr, move |path| {
                let v = rx.borrow().version;
                let p = *progress.borrow();
                let m = stats.borrow().clone();
                let f = *figures.borrow();
                async move {
                    crate::dashboard::route(
                        path,
                        || async { crate::dashboard::learner_status(&p, &f, m.as_ref()) },
                        || async { learner_metrics(v, &p, &f, m.as_ref()) },
                    )
                    .await
                }
            })
            .await
            .with_context(|| format!("binding metrics on {addr}"))?;
        }
        if let Some((ns, clients)) = shm {
            publish_shm(ns, clients, param_rx.clone(), traffic.clone(), bf16_params(cfg))?;
        }
        let board = match &tensorboard {
            Some(dir) => {
                let w = Arc::new(std::sync::Mutex::new(crate::tensorboard::EventWriter::create(dir)?));
                tokio::spawn(log_learner(w.clone(), param_rx.clone(), progress_rx.clone(), memory_stats.clone()));
                Some(w)
            }
            None => None,
        };
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .with_context(|| format!("binding {listen}"))?;
        tracing::info!(addr = %listener.local_addr()?, "learner serving hec.v1.Params");
        let (reporter, health) = tonic_health_reporter().await;
        let _keep = reporter;
        let (stop_tx, stop_rx) = watch::channel(false);
        let mut server_stop = stop_rx.clone();
        let gate = server_security.gate.clone();
        let server = tokio::spawn(
            server_security
                .builder()?
                .add_service(health)
                .add_service(ParamsGrpc::new(param_rx).with_traffic(traffic.clone()).with_bf16(bf16_params(cfg)).into_gated(gate))
                .serve_with_incoming_shutdown(
                    hec_proto::incoming(listener, server_security.connections),
                    async move {
                        let _ = server_stop.changed().await;
                    },
                ),
        );
        tokio::spawn(async move {
            shutdown_signal().await;
            let _ = stop_tx.send(true);
        });
        let loop_cfg = loop_config(cfg);
        let mut publisher = param_tx;
        let mut backoff = Duration::from_millis(100);
        let summary = loop {
            if *stop_rx.borrow() {
                break None;
            }
            let memory_client = match GrpcMemory::connect_with(memory.to_string(), usize::from(prefetch), &client_security).await {
                Ok(m) => m,
                Err(e) => {
                    tracing::warn!(error = %e, "memory server unreachable; retrying");
                    tokio::time::sleep(backoff).await;
                    backoff = (backoff * 2).min(Duration::from_secs(2));
                    continue;
                }
            };
            backoff = Duration::from_millis(100);
            match hec_learner::run_checkpointed(learner.as_mut(), &memory_client, &mut publisher, loop_cfg, stop_rx.clone(), checkpoint.as_ref(), Some(&progress_tx)).await {
                Ok(s) => break Some(s),
                Err(e) => {
                    // The memory went away mid-run: reconnect and go on with the same nets.
                    tracing::warn!(error = %e, steps = learner.steps(), "lost the memory server; reconnecting");
                    tokio::time::sleep(backoff).await;
                }
            }
        };
        if let Some(s) = &summary {
            tracing::info!(steps = s.steps, replans = s.replans, "learner stopped");
            if let Some(w) = &board {
                let mut w = w.lock().expect("event writer lock");
                w.scalars(
                    s.steps,
                    &[
                        ("learner/steps", s.steps as f64),
                        ("learner/replans", s.replans as f64),
                        ("learner/published", s.published as f64),
                        ("learner/update_seconds", s.update_seconds),
                        ("learner/fetch_seconds", s.fetch_seconds),
                        ("learner/replan_wait_seconds", s.replan_seconds),
                    ],
                )?;
                w.flush()?;
            }
        }
        if let Some(dir) = out {
            std::fs::create_dir_all(&dir)?;
            crate::embedded::write_checkpoint(&dir.join("checkpoint.json"), &learner.checkpoint())?;
            crate::embedded::write_acting(&dir.join(crate::eval::ACTING_PARAMS), &learner.acting_params())?;
            if let Some(s) = &summary {
                write_summary(&dir.join(LEARNER_SUMMARY), s)?;
            }
        }
        let _ = server.await;
        anyhow::Ok(())
    })
}

/// The distributed learner's loop settings: `train.publish_every` steps and at most one
/// publication per `train.publish_interval_ms` and per a snapshot's size over
/// `train.publish_bytes_per_s`, or, in lock step, a publication after every step as the
/// embedded mode makes.
pub fn loop_config(cfg: &Config) -> LoopConfig {
    let t = &cfg.train;
    LoopConfig {
        publish_every: if t.lock_step {
            1
        } else {
            t.publish_every as u64
        },
        publish_interval: if t.lock_step {
            Duration::ZERO
        } else {
            Duration::from_millis(t.publish_interval_ms)
        },
        publish_bytes_per_s: (!t.lock_step && t.publish_bytes_per_s > 0)
            .then_some(t.publish_bytes_per_s as f64),
        recent_max: 4096,
    }
}

/// Whether actors get their parameters in bfloat16 (`train.publish_bf16`, never in lock step).
fn bf16_params(cfg: &Config) -> bool {
    cfg.train.publish_bf16 && !cfg.train.lock_step
}

/// Every second until the receivers are gone: the parameter bytes sent so far, the
/// subscribers now, and the bytes per subscriber per second over the last 10 s.
async fn watch_param_traffic(
    traffic: Arc<hec_learner::grpc::ParamTraffic>,
    tx: watch::Sender<crate::dashboard::ParamFigures>,
) {
    let mut window = std::collections::VecDeque::new();
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    while !tx.is_closed() {
        tick.tick().await;
        let (bytes, subscribers) = traffic.totals();
        let now = tokio::time::Instant::now();
        window.push_back((now, bytes));
        if window.len() > 11 {
            window.pop_front();
        }
        let (then, before) = window[0];
        let seconds = (now - then).as_secs_f64();
        let rate = if seconds > 0.0 && subscribers > 0 {
            bytes.saturating_sub(before) as f64 / seconds / subscribers as f64
        } else {
            0.0
        };
        tx.send_replace(crate::dashboard::ParamFigures {
            bytes_sent: bytes,
            subscribers,
            bytes_per_subscriber_per_s: rate,
        });
    }
}

/// Every 5 s, at the learner's step count: `params/version`, the learner's live figures
/// (steps, version, updates/s, each timescale's loss), the actors' lag behind it and the
/// memory's size and re-plans (from the last stats poll); until the learner drops the sender.
async fn log_learner(
    w: Arc<std::sync::Mutex<crate::tensorboard::EventWriter>>,
    rx: watch::Receiver<Arc<ParamSet>>,
    progress: watch::Receiver<hec_learner::Progress>,
    memory: watch::Receiver<Option<hec_proto::v1::StatsReply>>,
) {
    let mut tick = tokio::time::interval(Duration::from_secs(5));
    loop {
        tick.tick().await;
        if rx.has_changed().is_err() {
            return;
        }
        // One snapshot of the loop: the version and the step count it was published at.
        let p = *progress.borrow();
        let stats = memory.borrow().clone();
        let acting = stats.as_ref().map(|m| m.acting_version).filter(|&v| v > 0);
        let mut values = vec![("params/version".to_string(), p.version as f64)];
        values.extend(crate::tensorboard::learner_scalars(&p, acting));
        if let Some(m) = &stats {
            values.extend([
                ("memory/size".to_string(), m.size as f64),
                ("memory/replans".to_string(), m.replans as f64),
                ("memory/replan_seconds".to_string(), m.replan_seconds),
            ]);
        }
        let mut w = w.lock().expect("event writer lock");
        let written = w.scalars(p.steps, &values).and_then(|()| w.flush());
        if let Err(e) = written {
            tracing::warn!(error = %e, "TensorBoard events not written; stopping them");
            return;
        }
    }
}

/// Polls the memory server's stats every second into `tx` (None while it does not answer),
/// until every receiver is gone.
async fn poll_memory_stats(
    addr: String,
    security: hec_proto::security::ClientSecurity,
    tx: watch::Sender<Option<hec_proto::v1::StatsReply>>,
) {
    use hec_proto::v1::memory_client::MemoryClient;
    let mut client = None;
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    while !tx.is_closed() {
        tick.tick().await;
        if client.is_none() {
            client = security.connect(&addr).await.ok().map(MemoryClient::new);
        }
        let Some(c) = client.as_mut() else {
            tx.send_replace(None);
            continue;
        };
        match c.stats(hec_proto::v1::StatsRequest {}).await {
            Ok(r) => {
                tx.send_replace(Some(r.into_inner()));
            }
            Err(_) => {
                client = None;
                tx.send_replace(None);
            }
        }
    }
}

/// The learner's metrics page.
fn learner_metrics(
    version: u64,
    p: &hec_learner::Progress,
    params: &crate::dashboard::ParamFigures,
    memory: Option<&hec_proto::v1::StatsReply>,
) -> String {
    use crate::metrics::{counter, gauge};
    let mut out = String::new();
    gauge(
        &mut out,
        "hec_learner_param_version",
        "Version of the newest published parameters (learner steps).",
        version as f64,
    );
    counter(
        &mut out,
        "hec_learner_steps_total",
        "Learner steps taken.",
        p.steps as f64,
    );
    gauge(
        &mut out,
        "hec_learner_updates_per_second",
        "Learner steps per second since the loop started.",
        p.updates_per_s,
    );
    for (name, help, loss) in [
        (
            "hec_learner_value_loss",
            "Mean value loss over the last 100 steps (memory timescale).",
            p.value_loss,
        ),
        (
            "hec_learner_policy_loss",
            "Mean policy loss over the last 100 policy updates.",
            p.policy_loss,
        ),
        (
            "hec_learner_termination_loss",
            "Mean termination loss over the last 100 termination updates.",
            p.termination_loss,
        ),
    ] {
        if let Some(x) = loss {
            gauge(&mut out, name, help, f64::from(x));
        }
    }
    counter(
        &mut out,
        "hec_learner_param_bytes_sent_total",
        "Bytes of parameter snapshots sent to subscribers (gRPC streams, and shared-memory snapshots times the subscribers each reached).",
        params.bytes_sent as f64,
    );
    gauge(
        &mut out,
        "hec_learner_param_subscribers",
        "Parameter subscribers: gRPC subscriptions open, shared-memory subscribers the last snapshot reached.",
        params.subscribers as f64,
    );
    gauge(
        &mut out,
        "hec_learner_param_bytes_per_subscriber_per_second",
        "Parameter bytes sent per subscriber per second over the last 10 s.",
        params.bytes_per_subscriber_per_s,
    );
    counter(
        &mut out,
        "hec_learner_fetch_seconds_total",
        "Seconds the learner waited for data from the memory (the rate limiter's waits included).",
        p.fetch_seconds,
    );
    counter(
        &mut out,
        "hec_learner_update_seconds_total",
        "Seconds in the learner's updates.",
        p.update_seconds,
    );
    gauge(
        &mut out,
        "hec_learner_fetch_wait_per_update_seconds",
        "Seconds waiting for data per learner step over the loop so far (near 0: the memory keeps ahead of the learner).",
        p.fetch_wait_per_update,
    );
    if let Some(lag) = memory.and_then(|m| crate::dashboard::actor_lag(p.version, m.acting_version))
    {
        gauge(&mut out, "hec_learner_actor_lag", "Learner steps between the newest parameters and those the newest stored transitions were acted with.", lag as f64);
    }
    crate::metrics::connections(&mut out);
    out
}

/// The file `hec learner --out DIR` writes its loop's summary to when it stops.
pub const LEARNER_SUMMARY: &str = "learner-summary.json";

/// The learner loop's counters as JSON: steps, re-plans, published snapshots and the seconds
/// spent updating, fetching batches and waiting for re-plans.
fn write_summary(path: &std::path::Path, s: &hec_learner::LoopSummary) -> Result<()> {
    let value = serde_json::json!({
        "steps": s.steps,
        "replans": s.replans,
        "published": s.published,
        "recent_value_loss": s.recent_value_loss,
        "recent_policy_loss": s.recent_policy_loss,
        "recent_termination_loss": s.recent_termination_loss,
        "update_seconds": s.update_seconds,
        "fetch_seconds": s.fetch_seconds,
        "replan_seconds": s.replan_seconds,
    });
    std::fs::write(path, serde_json::to_string_pretty(&value)? + "\n")
        .with_context(|| format!("writing {}", path.display()))
}

/// Publishes every snapshot `rx` sees over shared memory in `namespace`, from a thread of its
/// own, until the learner drops the sender.
fn publish_shm(
    namespace: &str,
    subscribers: usize,
    mut rx: watch::Receiver<Arc<ParamSet>>,
    traffic: Arc<hec_learner::grpc::ParamTraffic>,
    bf16: bool,
) -> Result<()> {
    use hec_proto::shm::{Names, ParamPublisher};
    use prost::Message as _;
    let names = Names::new(namespace)?;
    let wire = move |p: &ParamSet| -> hec_proto::v1::ParamSet {
        if bf16 {
            hec_proto::params_bf16(p)
        } else {
            p.clone().into()
        }
    };
    let first = wire(&rx.borrow_and_update());
    let rt = tokio::runtime::Handle::current();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name("hec-shm-params".into())
        .spawn(move || {
            // Every snapshot of these nets has the first one's size; the margin covers the
            // version.
            let publisher =
                match ParamPublisher::open(&names, first.encoded_len() + 64, subscribers)
                    .and_then(|p| p.publish(&first).map(|_| p))
                {
                    Ok(p) => {
                        let _ = ready_tx.send(Ok(names.params.clone()));
                        p
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
            loop {
                let changed = rt.block_on(async {
                    tokio::time::timeout(Duration::from_millis(50), rx.changed()).await
                });
                match changed {
                    Ok(Err(_)) => return,
                    Ok(Ok(())) => {
                        let p = wire(&rx.borrow_and_update());
                        match publisher.publish(&p) {
                            Ok(reached) => {
                                traffic.shm_subscribers.store(reached as u64, Ordering::Relaxed);
                                traffic.shm_bytes.fetch_add(
                                    (p.encoded_len() * reached) as u64,
                                    Ordering::Relaxed,
                                );
                            }
                            Err(e) => {
                                tracing::warn!(error = %e, "publishing parameters over shared memory")
                            }
                        }
                    }
                    Err(_) => {}
                }
                // Subscribers that joined get the newest snapshot now.
                if let Err(e) = publisher.update_connections() {
                    tracing::debug!(error = %e, "connecting shm parameter subscribers");
                }
            }
        })?;
    let service = ready_rx
        .recv()
        .context("the shm publisher thread ended")??;
    tracing::info!(%service, "learner publishing parameters over shared memory");
    Ok(())
}

async fn tonic_health_reporter() -> (
    tonic_health::server::HealthReporter,
    tonic_health::pb::health_server::HealthServer<impl tonic_health::pb::health_server::Health>,
) {
    let (reporter, service) = tonic_health::server::health_reporter();
    reporter
        .set_serving::<hec_proto::v1::params_server::ParamsServer<ParamsGrpc>>()
        .await;
    (reporter, service)
}

/// A sink's acknowledged, dropped and rejected chunk counters.
/// A sink's acknowledged chunks, dropped chunks, refused chunks, acknowledged steps.
type SinkCounters = (
    Arc<AtomicU64>,
    Arc<AtomicU64>,
    Arc<AtomicU64>,
    Arc<AtomicU64>,
);

/// One environment loop's transport.
enum Sink {
    Grpc(Box<GrpcSink>),
    Shm(ShmSink),
}

impl Sink {
    fn counters(&self) -> SinkCounters {
        match self {
            Sink::Grpc(s) => (
                s.acked.clone(),
                s.dropped.clone(),
                s.rejected.clone(),
                s.acked_steps.clone(),
            ),
            Sink::Shm(s) => (
                s.acked.clone(),
                s.dropped.clone(),
                s.rejected.clone(),
                s.acked_steps.clone(),
            ),
        }
    }
}

impl hec_actor::TrajectorySink for Sink {
    async fn push(
        &mut self,
        chunk: hec_core::trajectory::Chunk,
    ) -> Result<(), hec_actor::ActorError> {
        match self {
            Sink::Grpc(s) => s.push(chunk).await,
            Sink::Shm(s) => s.push(chunk).await,
        }
    }
}

/// Actor settings: `hec actor`'s flags.
#[derive(Clone, Debug, clap::Args)]
pub struct ActorArgs {
    /// Transport to the memory: grpc, or shm (iceoryx2 shared memory on this host).
    #[arg(long, default_value = "grpc")]
    pub transport: hec_actor::Transport,
    /// The memory server (gRPC transport).
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    pub memory: String,
    /// The learner's parameter service, or `shm` for its shared-memory snapshots.
    #[arg(long, default_value = "http://127.0.0.1:50052")]
    pub params: String,
    /// The iceoryx2 namespace shared with the memory server and the learner.
    #[arg(long, default_value = "default")]
    pub shm_namespace: String,
    /// Write every finished episode to this CSV (the columns of `hec train`'s metrics.csv;
    /// one file per environment loop, `<stem>-<env index>.csv`, when --envs > 1).
    #[arg(long)]
    pub episodes_csv: Option<PathBuf>,
    /// Environments in this process.
    #[arg(long, default_value_t = 1)]
    pub envs: usize,
    /// First actor id (environment loop i takes id + i; trajectory ids carry it in their top
    /// 24 bits). Default: handed out by the memory server at --memory, so that replicas
    /// started alike (`docker compose --scale`, a Kubernetes Deployment) never share one.
    #[arg(long = "id")]
    pub actor_id: Option<u32>,
    /// Episodes per environment (default: until stopped).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Environment steps per environment: each stops after the episode in which it reaches
    /// them (default: no step budget; with --episodes, whichever comes first).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Write TensorBoard event files of every episode here (one subdirectory per
    /// environment loop, `actor-<id>`, at the loop's step count).
    #[arg(long, env = "HEC_TENSORBOARD_DIR")]
    pub tensorboard: Option<PathBuf>,
    /// Serve Prometheus metrics on this address (GET /metrics).
    #[arg(long)]
    pub metrics: Option<SocketAddr>,
    /// Token and TLS towards the memory server and the learner.
    #[command(flatten)]
    pub security: crate::security::ClientArgs,
}

/// Runs `args.envs` environment loops until they finish their episodes or a signal arrives.
pub fn actor(cfg: &Config, args: &ActorArgs) -> Result<()> {
    cfg.validate()?;
    let security = args.security.client()?;
    if args.envs == 0 || args.envs > 256 {
        bail!("--envs must be 1 to 256");
    }
    if let Some(id) = args.actor_id {
        if id == 0 || u64::from(id) + args.envs as u64 > u64::from(hec_memory::MAX_ACTOR_ID) {
            bail!(
                "--id {id} with --envs {}: the ids {id}..{} must lie in 1..{}",
                args.envs,
                u64::from(id) + args.envs as u64,
                hec_memory::MAX_ACTOR_ID
            );
        }
    }
    runtime()?.block_on(async {
        let mut tasks = tokio::task::JoinSet::new();
        let steps = Arc::new(AtomicU64::new(0));
        let version = Arc::new(AtomicU64::new(0));
        let spec = crate::env_spec(cfg)?;
        // Chunks of at least 16 steps, for the transport's sake; in lock step exactly as the
        // embedded mode makes them.
        let chunk_len = if cfg.train.lock_step {
            cfg.train.chunk_len
        } else {
            cfg.train.chunk_len.max(16)
        };
        // One parameter subscription for the process, read by every environment loop.
        let params = if args.params == "shm" {
            hec_actor::shm::subscribe(&args.shm_namespace)?
        } else {
            GrpcParams::spawn_with(args.params.clone(), security.clone())
        };
        let mut sinks = Vec::new();
        for _ in 0..args.envs {
            sinks.push(if args.transport == hec_actor::Transport::Shm {
                let max_bytes =
                    hec_proto::shm::chunk_bytes_bound(chunk_len, spec.obs_dim, spec.actions.dim());
                // No further ahead of the memory's answers than its rate limiter lets
                // a gRPC actor be.
                Sink::Shm(
                    ShmSink::new(&args.shm_namespace, max_bytes, 256)?
                        .with_max_ahead(cfg.train.ratio_slack),
                )
            } else {
                Sink::Grpc(Box::new(
                    GrpcSink::new(args.memory.clone(), 256).with_security(security.clone()),
                ))
            });
        }
        // Ids after the sinks: a sink that cannot open fails before any id is taken.
        let first_id = match args.actor_id {
            Some(id) => id,
            None => {
                let name = std::fs::read_to_string("/etc/hostname")
                    .map(|s| s.trim().to_string())
                    .unwrap_or_default();
                let id = hec_actor::grpc::register(
                    &args.memory,
                    &security,
                    args.envs as u32,
                    &name,
                    std::time::Duration::from_secs(600),
                )
                .await
                .context("taking actor ids from the memory server (or pass --id)")?;
                tracing::info!(
                    first = id,
                    count = args.envs,
                    "actor ids from the memory server"
                );
                id
            }
        };
        if let Some(addr) = args.metrics {
            let counters: Vec<_> = sinks.iter().map(|s| s.counters()).collect();
            let (steps, version) = (steps.clone(), version.clone());
            crate::metrics::serve(addr, move || {
                let sum =
                    |f: &dyn Fn(&SinkCounters) -> u64| counters.iter().map(f).sum::<u64>() as f64;
                let acked = sum(&|c| c.0.load(Ordering::Relaxed));
                let dropped = sum(&|c| c.1.load(Ordering::Relaxed));
                let rejected = sum(&|c| c.2.load(Ordering::Relaxed));
                let acked_steps = sum(&|c| c.3.load(Ordering::Relaxed));
                let (st, v) = (
                    steps.load(Ordering::Relaxed) as f64,
                    version.load(Ordering::Relaxed) as f64,
                );
                async move {
                    use crate::metrics::{counter, gauge};
                    let mut out = String::new();
                    counter(
                        &mut out,
                        "hec_actor_steps_total",
                        "Environment steps (finished episodes).",
                        st,
                    );
                    counter(
                        &mut out,
                        "hec_actor_chunks_acked_total",
                        "Chunks acknowledged by the memory.",
                        acked,
                    );
                    counter(
                        &mut out,
                        "hec_actor_steps_acked_total",
                        "Steps of the chunks acknowledged by the memory.",
                        acked_steps,
                    );
                    counter(
                        &mut out,
                        "hec_actor_chunks_dropped_total",
                        "Chunks dropped from a full buffer while the memory was away.",
                        dropped,
                    );
                    counter(
                        &mut out,
                        "hec_actor_chunks_rejected_total",
                        "Chunks the memory refused.",
                        rejected,
                    );
                    gauge(
                        &mut out,
                        "hec_actor_param_version",
                        "Parameter version acting at the last episode end.",
                        v,
                    );
                    out
                }
            })
            .await
            .with_context(|| format!("binding metrics on {addr}"))?;
        }
        for (i, mut sink) in sinks.into_iter().enumerate() {
            let cfg = cfg.clone();
            let args = args.clone();
            let mut params = params.clone();
            let (steps, version) = (steps.clone(), version.clone());
            tasks.spawn(async move {
                let id = first_id + i as u32;
                let seed = cfg.seed ^ (u64::from(id) << 20);
                let mut environment = crate::make_env(&cfg, seed)?;
                let spec = environment.spec();
                let mut policy = agent::build_policy(&cfg, &spec)?;
                let actor_cfg = ActorConfig {
                    actor_id: id,
                    episodes: args.episodes.unwrap_or(usize::MAX),
                    max_steps: args.steps,
                    learning_starts: cfg.train.learning_starts / args.envs.max(1),
                    chunk_len,
                    seed,
                    map_last_episodes: 0,
                };
                let (tx, mut rx) = mpsc::unbounded_channel();
                let mut csv = match &args.episodes_csv {
                    Some(path) => {
                        let path = if args.envs > 1 {
                            path.with_file_name(format!(
                                "{}-{i}.csv",
                                path.file_stem()
                                    .and_then(|s| s.to_str())
                                    .unwrap_or("episodes")
                            ))
                        } else {
                            path.clone()
                        };
                        let mut f = std::io::BufWriter::new(
                            std::fs::File::create(&path)
                                .with_context(|| format!("creating {}", path.display()))?,
                        );
                        use std::io::Write as _;
                        writeln!(f, "{}", crate::embedded::csv_header(cfg.num_options()))?;
                        Some(f)
                    }
                    None => None,
                };
                let mut board = match &args.tensorboard {
                    Some(dir) => {
                        Some(crate::tensorboard::EventWriter::create(&dir.join(format!("actor-{id}")))?)
                    }
                    None => None,
                };
                let logger = tokio::spawn(async move {
                    let mut loop_steps = 0u64;
                    while let Some(r) = rx.recv().await {
                        let r: hec_actor::EpisodeReport = r;
                        if let Some(f) = csv.as_mut() {
                            use std::io::Write as _;
                            let _ = writeln!(f, "{}", crate::embedded::csv_row(&r));
                            let _ = f.flush();
                        }
                        loop_steps += r.steps as u64;
                        if let Some(w) = board.as_mut() {
                            let values = crate::tensorboard::episode_scalars(&r);
                            if let Err(e) = w.scalars(loop_steps, &values).and_then(|()| w.flush()) {
                                tracing::warn!(error = %e, "TensorBoard events not written; stopping them");
                                board = None;
                            }
                        }
                        steps.fetch_add(r.steps as u64, Ordering::Relaxed);
                        version.store(r.version, Ordering::Relaxed);
                        if r.episode.is_multiple_of(20) {
                            tracing::info!(
                                actor = id,
                                episode = r.episode,
                                steps = r.steps,
                                version = r.version,
                                "episode"
                            );
                        }
                    }
                });
                let out = hec_actor::run(
                    &actor_cfg,
                    environment.as_mut(),
                    policy.as_mut(),
                    &mut sink,
                    &mut params,
                    tx,
                )
                .await;
                let _ = logger.await;
                out.map_err(anyhow::Error::from)
            });
        }
        tokio::select! {
            _ = shutdown_signal() => {
                tracing::info!("actor stopping");
                Ok(())
            }
            r = async {
                while let Some(r) = tasks.join_next().await {
                    r??;
                }
                anyhow::Ok(())
            } => r,
        }
    })
}

/// The learner's current parameter version, read over gRPC (for tests and monitoring).
pub async fn latest_version(params: &str) -> Result<u64> {
    let mut c = hec_proto::v1::params_client::ParamsClient::new(
        hec_proto::connect(params.to_string()).await?,
    );
    let p = c
        .get_latest(hec_proto::v1::GetLatestRequest {})
        .await?
        .into_inner();
    Ok(p.version)
}
