//! `hec query`: memory contents and stats from the command line, over gRPC.

use anyhow::{Context, Result};
use hec_proto::v1::memory_client::MemoryClient;
use hec_proto::v1::{self as pb};

/// What to ask.
#[derive(Clone, Debug)]
pub enum Query {
    /// Size, capacity, rates, re-plans, option usage.
    Stats,
    /// One trajectory by id, with its planned returns.
    Trajectory(u64),
    /// The k trajectories with the highest stored reward.
    TopK(u32),
    /// A page of trajectories, newest first, with filters.
    List {
        /// Only trajectories in which this option ran.
        option: Option<u32>,
        /// Lowest total reward.
        min_reward: Option<f64>,
        /// Highest total reward.
        max_reward: Option<f64>,
        /// Page size.
        page_size: u32,
        /// Token from the previous page.
        page_token: String,
    },
    /// The k stored transitions nearest to a state.
    Nearest(Vec<f32>, u32),
}

/// Runs `query` against the memory at `addr` and returns what to print (JSON).
pub fn run(
    addr: &str,
    query: Query,
    security: &hec_proto::security::ClientSecurity,
) -> Result<String> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("building the runtime")?;
    rt.block_on(async {
        let mut c = MemoryClient::new(security.connect(addr).await.with_context(|| {
            format!(
                "connecting to {addr} (is a memory server running there? Start one with \
                         `hec memory-server --listen 127.0.0.1:50051`, or the whole stack with \
                         `docker compose -f deploy/docker-compose.yml up`)"
            )
        })?)
        .max_decoding_message_size(hec_proto::MAX_MESSAGE_BYTES);
        let v = match query {
            Query::Stats => {
                let s = c.stats(pb::StatsRequest {}).await?.into_inner();
                serde_json::json!({
                    "size": s.size, "capacity": s.capacity, "trajectories": s.trajectories,
                    "inserted": s.inserted, "samples": s.samples,
                    "inserts_per_s": s.inserts_per_s, "samples_per_s": s.samples_per_s,
                    "replans": s.replans, "replan_version": s.replan_version,
                    "replan_seconds": s.replan_seconds, "option_usage": s.option_usage,
                    "recovery_lost_bytes": s.recovery_lost_bytes,
                    "recovery_unapplied_chunks": s.recovery_unapplied_chunks,
                    "acting_version": s.acting_version, "snapshots": s.snapshots,
                })
            }
            Query::Trajectory(id) => {
                let t = c
                    .get_trajectory(pb::GetTrajectoryRequest { id })
                    .await?
                    .into_inner();
                let steps = hec_core::trajectory::Chunk::try_from(t.steps.unwrap_or_default())?;
                serde_json::json!({
                    "id": steps.trajectory, "first_step": steps.first_step,
                    "obs_dim": steps.obs_dim, "action_dim": steps.action_dim,
                    "obs": steps.obs, "actions": steps.actions, "rewards": steps.rewards,
                    "options": steps.options, "flags": steps.flags, "versions": steps.versions,
                    "r1": t.r1, "r2": t.r2, "total_reward": t.total_reward, "finished": t.finished,
                })
            }
            Query::TopK(k) => summaries(c.top_k(pb::TopKRequest { k }).await?.into_inner()),
            Query::List {
                option,
                min_reward,
                max_reward,
                page_size,
                page_token,
            } => summaries(
                c.list_trajectories(pb::ListTrajectoriesRequest {
                    option,
                    min_reward,
                    max_reward,
                    recent: None,
                    page_size,
                    page_token,
                })
                .await?
                .into_inner(),
            ),
            Query::Nearest(obs, k) => {
                let r = c.nearest(pb::NearestRequest { obs, k }).await?.into_inner();
                serde_json::Value::Array(
                    r.transitions
                        .into_iter()
                        .map(|t| {
                            serde_json::json!({
                                "trajectory": t.trajectory, "step": t.step, "obs": t.obs,
                                "action": t.action, "reward": t.reward, "option": t.option,
                                "r1": t.r1, "r2": t.r2, "distance": t.distance,
                            })
                        })
                        .collect(),
                )
            }
        };
        Ok(serde_json::to_string_pretty(&v)?)
    })
}

fn summaries(r: pb::ListTrajectoriesReply) -> serde_json::Value {
    serde_json::json!({
        "trajectories": r.trajectories.into_iter().map(|t| serde_json::json!({
            "id": t.id, "first_step": t.first_step, "stored_steps": t.stored_steps,
            "total_reward": t.total_reward, "finished": t.finished,
            "main_option": t.main_option, "last_seq": t.last_seq,
        })).collect::<Vec<_>>(),
        "next_page_token": r.next_page_token,
    })
}

/// Asks the standard gRPC health service at `addr` for the overall status; Ok when SERVING.
pub fn health(
    addr: &str,
    timeout_s: f64,
    security: &hec_proto::security::ClientSecurity,
) -> Result<()> {
    use tonic_health::pb::health_check_response::ServingStatus;
    use tonic_health::pb::{health_client::HealthClient, HealthCheckRequest};
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("building the runtime")?;
    rt.block_on(async {
        let check = async {
            let mut c = HealthClient::new(security.connect(addr).await?);
            let r = c
                .check(HealthCheckRequest {
                    service: String::new(),
                })
                .await?
                .into_inner();
            anyhow::Ok(r.status)
        };
        let status = tokio::time::timeout(std::time::Duration::from_secs_f64(timeout_s), check)
            .await
            .with_context(|| format!("{addr} did not answer within {timeout_s} s"))??;
        if status == ServingStatus::Serving as i32 {
            Ok(())
        } else {
            anyhow::bail!("{addr} is not serving (status {status})")
        }
    })
}
