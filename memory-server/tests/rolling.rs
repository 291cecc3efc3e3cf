//! The rolling re-plan (`memory.replan = "rolling"`): each target set re-evaluates the next
//! slice of stored slots, round the ring, and re-walks the trajectories with a step among them;
//! once the slices have gone round, the table is what a full re-plan makes of it.

mod common;

use hec_memory::{EpisodicMemory, ReplanMode, ServiceConfig};
use std::time::Duration;

fn config(slice: usize) -> ServiceConfig {
    ServiceConfig {
        memory: common::config(1000),
        ratio: 1.0,
        min_size: 1,
        slack: 1_000_000,
        seed: 1,
        queue: 64,
        replan: ReplanMode::Rolling { slice },
    }
}

fn targets(version: u64) -> hec_core::agent::ParamSet {
    hec_core::agent::ParamSet {
        version,
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rolling_replans_go_round_the_memory_and_end_where_a_full_replan_does() {
    let cfg = config(290);
    let (h, _task) = hec_memory::spawn(
        cfg.clone(),
        Box::new(|p| Ok(Box::new(common::FakeTargets::new(p.version)))),
    )
    .expect("memory");
    // 35 trajectories of 20 steps, stored in slots 20·t .. 20·t + 20.
    for traj in 0..35u64 {
        h.insert(common::chunk(traj, 0, 20, 0)).await.unwrap();
    }
    let versions = |traj: u64| {
        let h = h.clone();
        async move {
            h.query(move |m| m.planned(traj))
                .await
                .unwrap()
                .unwrap()
                .iter()
                .map(|s| s.planned_with)
                .collect::<Vec<_>>()
        }
    };

    // Slots 0..290: trajectories 0–13 whole and the first half of 14.
    let s = h.set_targets(targets(5)).await.unwrap();
    assert_eq!((s.transitions, s.trajectories, s.version), (290, 15, 5));
    for traj in 0..14 {
        assert!(versions(traj).await.iter().all(|&v| v == 5), "{traj}");
    }
    // Trajectory 14's later half still holds no evaluation: its returns depend on it.
    assert!(versions(14).await.iter().all(|&v| v == 0));
    for traj in 15..35 {
        assert!(versions(traj).await.iter().all(|&v| v == 0), "{traj}");
    }

    // Slots 290..580, then 580..700 and round to 0..170: the same cost each time.
    let s = h.set_targets(targets(5)).await.unwrap();
    assert_eq!((s.transitions, s.trajectories), (290, 15));
    let s = h.set_targets(targets(5)).await.unwrap();
    assert_eq!((s.transitions, s.trajectories), (290, 6 + 9));

    // Every slot has been evaluated with version 5: the table equals a full re-plan's.
    let mut reference = EpisodicMemory::new(cfg.memory).unwrap();
    for traj in 0..35u64 {
        reference
            .insert(&common::chunk(traj, 0, 20, 0), None)
            .unwrap();
    }
    reference.replan(&mut common::FakeTargets::new(5));
    for traj in 0..35u64 {
        let got = h.query(move |m| m.planned(traj)).await.unwrap();
        assert_eq!(got, reference.planned(traj), "trajectory {traj}");
    }
    let stats = h.stats().await.unwrap();
    assert_eq!((stats.replans, stats.replan_version), (3, 5));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn transitions_stored_during_a_rolling_replan_are_planned_with_its_targets() {
    // 10 slots per piece at 40 ms: a slice of 200 takes about 0.8 s.
    let (h, _task) = hec_memory::spawn(
        ServiceConfig {
            memory: hec_memory::MemoryConfig {
                replan_batch: 10,
                ..common::config(1000)
            },
            ..config(200)
        },
        Box::new(|p| {
            Ok(Box::new(common::SlowFake(
                common::FakeTargets::new(p.version),
                Duration::from_millis(40),
            )))
        }),
    )
    .expect("memory");
    for traj in 0..30u64 {
        h.insert(common::chunk(traj, 0, 20, 0)).await.unwrap();
    }
    let replanner = h.clone();
    let replan = tokio::spawn(async move { replanner.set_targets(targets(7)).await });
    tokio::time::sleep(Duration::from_millis(200)).await;
    h.insert(common::chunk(100, 0, 10, 0)).await.unwrap();
    assert!(!replan.is_finished(), "the re-plan is still running");
    let s = replan.await.unwrap().expect("the re-plan");
    // The slice (trajectories 0–9) and the 10 steps that arrived meanwhile.
    assert_eq!((s.transitions, s.trajectories), (210, 11));
    for traj in (0..10).chain([100]) {
        let p = h.query(move |m| m.planned(traj)).await.unwrap().unwrap();
        assert!(p.iter().all(|s| s.planned_with == 7), "{traj}: {p:?}");
    }
    // Outside the slice nothing was evaluated yet.
    let p = h.query(|m| m.planned(10)).await.unwrap().unwrap();
    assert!(p.iter().all(|s| s.planned_with == 0));
}
