//! The live dashboard of the memory server and the learner: one HTML page (`GET /` on the
//! process's metrics port, beside `GET /metrics`) whose small script polls `GET /api/status`
//! every second and draws what it gets. No external assets: the page is this crate's
//! `dashboard.html`, the JSON is built here.
//!
//! `/api/status` holds what the process knows:
//! - `memory`: the memory's counters (size, capacity, trajectories, inserted, samples,
//!   re-plans, option usage, the newest acting version) — the memory server's own, or the
//!   learner's last poll of its memory server over gRPC;
//! - `learner`: the learner's steps, version, updates/s and each timescale's loss;
//! - `actor_lag`: the learner's version minus the newest version stored transitions were
//!   acted with (learner only);
//! - `top`: the stored trajectories with the highest total reward (memory server only);
//! - `option_map`: for Four Rooms and the point mazes, stored transitions per place and
//!   option (memory server only).

use crate::metrics::Page;
use hec_core::env::PlaceMap;
use hec_learner::Progress;
use hec_memory::{MemoryHandle, TrajectorySummary};
use hec_proto::v1 as pb;
use serde_json::{json, Value};
use std::sync::Arc;

/// The page.
pub const PAGE: &str = include_str!("dashboard.html");

/// Trajectories in the dashboard's top list.
pub const TOP: usize = 10;

/// The dashboard's routes on top of the metrics page: `/` and `/api/status` (from
/// `status()`), `/metrics` (from `metrics()`).
pub async fn route<S, SF, M, MF>(path: String, status: S, metrics: M) -> Option<Page>
where
    S: FnOnce() -> SF,
    SF: std::future::Future<Output = Value>,
    M: FnOnce() -> MF,
    MF: std::future::Future<Output = String>,
{
    match path.as_str() {
        "/" | "/index.html" => Some(("text/html; charset=utf-8", PAGE.to_string())),
        "/api/status" => Some(("application/json", status().await.to_string())),
        "/metrics" => Some((crate::metrics::PROMETHEUS_TEXT, metrics().await)),
        _ => None,
    }
}

/// The memory's counters as its gRPC stats give them (the memory server makes them with
/// [`hec_memory::grpc::stats_reply`]; the learner polls them).
pub fn memory_figures(s: &pb::StatsReply) -> Value {
    json!({
        "size": s.size,
        "capacity": s.capacity,
        "trajectories": s.trajectories,
        "inserted": s.inserted,
        "samples": s.samples,
        "replans": s.replans,
        "replan_version": s.replan_version,
        "replan_seconds": s.replan_seconds,
        "option_usage": s.option_usage,
        "acting_version": s.acting_version,
    })
}

/// The learner's live figures.
pub fn learner_figures(p: &Progress) -> Value {
    json!({
        "steps": p.steps,
        "version": p.version,
        "published": p.published,
        "replans": p.replans,
        "updates_per_s": p.updates_per_s,
        "value_loss": p.value_loss,
        "policy_loss": p.policy_loss,
        "termination_loss": p.termination_loss,
        "update_seconds": p.update_seconds,
        "fetch_seconds": p.fetch_seconds,
        "replan_seconds": p.replan_seconds,
        "fetch_wait_per_update": p.fetch_wait_per_update,
    })
}

/// What the learner sends its parameter subscribers.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ParamFigures {
    /// Bytes of snapshots sent so far, to all subscribers over both transports.
    pub bytes_sent: u64,
    /// Subscribers now (gRPC streams open, shared-memory subscribers reached).
    pub subscribers: u64,
    /// Bytes per second per subscriber over the last 10 s.
    pub bytes_per_subscriber_per_s: f64,
}

/// The `k` trajectories with the highest total reward; among equal rewards (every solved
/// episode of Four Rooms earns 1) the finished ones first, the shortest first (the fewest
/// steps to the goal), then the lower id. `length` is the episode's steps so far, evicted
/// ones included (`first_step` + the stored ones).
pub fn top_trajectories(mut all: Vec<TrajectorySummary>, k: usize) -> Value {
    let length = |t: &TrajectorySummary| u64::from(t.first_step) + u64::from(t.stored_steps);
    all.sort_by(|a, b| {
        b.total_reward
            .total_cmp(&a.total_reward)
            .then(b.finished.cmp(&a.finished))
            .then(length(a).cmp(&length(b)))
            .then(a.id.cmp(&b.id))
    });
    all.truncate(k);
    Value::Array(
        all.iter()
            .map(|t| {
                json!({
                    // As a string: ids pass 2^53, past which JSON readers round numbers.
                    "id": t.id.to_string(),
                    "actor": t.id >> 40,
                    "steps": t.stored_steps,
                    "length": length(t),
                    "reward": t.total_reward,
                    "finished": t.finished,
                    "main_option": t.main_option,
                })
            })
            .collect(),
    )
}

/// Stored transitions per place and option on `map`: the places with any, as
/// `[row, column, [count per option]]`.
pub fn option_map(map: &PlaceMap, counts: &[Vec<u64>]) -> Value {
    let cells: Vec<Value> = map
        .cells
        .iter()
        .zip(counts)
        .filter(|(_, c)| c.iter().any(|&n| n > 0))
        .map(|(&(r, c), n)| json!([r, c, n]))
        .collect();
    json!({"rows": map.rows, "cols": map.cols, "cells": cells})
}

/// The memory server's `/api/status`.
pub async fn memory_status(h: &MemoryHandle, map: Option<Arc<PlaceMap>>) -> Value {
    let stats = match h.stats().await {
        Ok(s) => s,
        Err(e) => return json!({"process": "memory-server", "error": e.to_string()}),
    };
    let contents = h
        .query(move |m| {
            let counts = map.as_ref().map(|pm| {
                (
                    pm.clone(),
                    m.option_counts_by(pm.cells.len(), |s| pm.place(s)),
                )
            });
            (m.summaries(), counts)
        })
        .await;
    let (top, map) = match contents {
        Ok((all, counts)) => (
            top_trajectories(all, TOP),
            counts.map_or(Value::Null, |(pm, c)| option_map(&pm, &c)),
        ),
        Err(_) => (Value::Array(vec![]), Value::Null),
    };
    let mut memory = memory_figures(&hec_memory::grpc::stats_reply(&stats));
    memory["uptime_seconds"] = json!(stats.uptime_seconds);
    json!({
        "process": "memory-server",
        "at": now(),
        "memory": memory,
        "top": top,
        "option_map": map,
    })
}

/// The learner's `/api/status`: its progress and its last view of the memory.
pub fn learner_status(
    p: &Progress,
    params: &ParamFigures,
    memory: Option<&pb::StatsReply>,
) -> Value {
    json!({
        "process": "learner",
        "at": now(),
        "learner": learner_figures(p),
        "params": {
            "bytes_sent": params.bytes_sent,
            "subscribers": params.subscribers,
            "bytes_per_subscriber_per_s": params.bytes_per_subscriber_per_s,
        },
        "memory": memory.map_or(Value::Null, memory_figures),
        "actor_lag": memory.and_then(|m| actor_lag(p.version, m.acting_version)),
    })
}

/// Seconds since the Unix epoch: when a status was taken (the page's rates divide by its
/// differences, not by the browser's clock).
fn now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// How many learner steps the newest stored transitions' parameters are behind `version`
/// (None before any transition arrived).
pub fn actor_lag(version: u64, acting_version: u64) -> Option<u64> {
    (acting_version > 0).then(|| version.saturating_sub(acting_version))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(id: u64, reward: f64) -> TrajectorySummary {
        TrajectorySummary {
            id,
            first_step: 0,
            stored_steps: 3,
            total_reward: reward,
            finished: true,
            main_option: 1,
            options: 0b10,
            last_seq: id,
        }
    }

    #[test]
    fn among_equal_rewards_the_top_list_puts_finished_and_shorter_episodes_first() {
        let mut long = summary(1, 1.0);
        long.stored_steps = 40;
        let mut evicted = summary(2, 1.0);
        evicted.first_step = 30;
        evicted.stored_steps = 5;
        let mut open = summary(3, 1.0);
        open.finished = false;
        open.stored_steps = 1;
        let short = summary(4, 1.0);
        let top = top_trajectories(vec![long, evicted, open, short], 4);
        let order: Vec<(String, u64)> = top
            .as_array()
            .unwrap()
            .iter()
            .map(|t| {
                (
                    t["id"].as_str().unwrap().to_string(),
                    t["length"].as_u64().unwrap(),
                )
            })
            .collect();
        let want = [("4", 3), ("2", 35), ("1", 40), ("3", 1)];
        assert_eq!(
            order,
            want.map(|(i, l)| (i.to_string(), l)).to_vec(),
            "the finished by length, then the unfinished"
        );
    }

    #[test]
    fn the_top_list_is_by_reward_then_id_and_names_the_actor() {
        let all = vec![
            summary(5, 1.0),
            summary((7 << 40) | 2, 3.0),
            summary(1, 1.0),
            summary(9, -2.0),
        ];
        let top = top_trajectories(all, 3);
        let ids: Vec<u64> = top
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t["id"].as_str().unwrap().parse().unwrap())
            .collect();
        assert_eq!(ids, vec![(7 << 40) | 2, 1, 5]);
        assert_eq!(top[0]["actor"], 7);
    }

    #[test]
    fn the_option_map_lists_only_visited_places_at_their_cells() {
        let mut cfg = hec_core::config::Config::defaults_for(hec_core::config::AlgoName::Optionem);
        cfg.env.name = "four-rooms".into();
        let map = hec_core::env::place_map(&cfg.env).unwrap();
        let mut counts = vec![vec![0u64; 4]; map.cells.len()];
        counts[0] = vec![2, 0, 1, 0];
        counts[25] = vec![0, 0, 0, 4];
        let v = option_map(&map, &counts);
        let cells = v["cells"].as_array().unwrap();
        assert_eq!(cells.len(), 2);
        let (r, c) = map.cells[25];
        assert_eq!(cells[1], json!([r, c, [0, 0, 0, 4]]));
        assert_eq!(
            (v["rows"].as_u64(), v["cols"].as_u64()),
            (Some(13), Some(13))
        );
    }

    #[test]
    fn lag_needs_a_stored_transition() {
        assert_eq!(actor_lag(500, 0), None);
        assert_eq!(actor_lag(500, 480), Some(20));
        assert_eq!(actor_lag(10, 12), Some(0));
    }
}
