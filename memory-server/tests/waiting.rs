//! Inserts the rate limiter holds back: checked before they wait, bounded, and dropped when
//! their caller gives up, so that nothing a caller saw fail is stored afterwards.

use hec_memory::{MemoryHandle, RequestError, ServiceConfig, MAX_WAITING_INSERTS};
use std::time::Duration;

mod common;

/// A memory whose limiter holds inserts once 2 transitions run ahead of the samples.
fn held() -> MemoryHandle {
    let (h, _task) = hec_memory::spawn(
        ServiceConfig {
            memory: common::config(100_000),
            ratio: 1.0,
            min_size: 1,
            slack: 2,
            seed: 1,
            queue: 64,
            replan: Default::default(),
        },
        Box::new(|_| Err("no target nets here".into())),
    )
    .expect("memory");
    h
}

/// Fills the slack so that the next insert waits.
async fn fill(h: &MemoryHandle) {
    h.insert(common::chunk(1, 0, 1, 0)).await.unwrap();
    h.insert(common::chunk(1, 1, 2, 0)).await.unwrap();
}

#[tokio::test]
async fn a_held_insert_that_could_never_be_stored_is_refused_at_once() {
    let h = held();
    fill(&h).await;
    let mut bad = common::chunk(2, 0, 4, 0);
    bad.rewards[1] = f32::NAN;
    let r = tokio::time::timeout(Duration::from_secs(5), h.insert(bad))
        .await
        .expect("refused without waiting for the learner");
    assert!(matches!(r, Err(RequestError::Invalid(_))), "{r:?}");
}

#[tokio::test]
async fn an_insert_whose_caller_gave_up_is_never_stored() {
    let h = held();
    fill(&h).await;
    let h2 = h.clone();
    let gone = tokio::spawn(async move { h2.insert(common::chunk(3, 0, 4, 0)).await });
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(h.stats().await.unwrap().waiting_inserts, 1);
    gone.abort();
    let _ = gone.await;
    // The learner catches up (the first transition filled min_size and owes no sample): the
    // limiter would let the insert through now.
    for _ in 0..2 {
        tokio::time::timeout(Duration::from_secs(5), h.sample(1, 1))
            .await
            .unwrap()
            .unwrap();
    }
    let s = h.stats().await.unwrap();
    assert_eq!(
        (s.size, s.waiting_inserts),
        (3, 0),
        "nothing of trajectory 3"
    );
    // Its resend starts the trajectory afresh, as it must: step 0 was never stored.
    tokio::time::timeout(Duration::from_secs(5), h.insert(common::chunk(3, 0, 1, 0)))
        .await
        .unwrap()
        .expect("the resend is stored");
}

#[tokio::test]
async fn the_waiting_inserts_are_bounded_and_the_next_is_refused_as_busy() {
    let h = held();
    fill(&h).await;
    let mut waiting = Vec::new();
    for traj in 0..MAX_WAITING_INSERTS as u64 {
        let h2 = h.clone();
        waiting.push(tokio::spawn(async move {
            h2.insert(common::chunk(100 + traj, 0, 1, 0)).await
        }));
    }
    for _ in 0..100 {
        if h.stats().await.unwrap().waiting_inserts == MAX_WAITING_INSERTS {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(
        h.stats().await.unwrap().waiting_inserts,
        MAX_WAITING_INSERTS
    );
    let r = tokio::time::timeout(Duration::from_secs(5), h.insert(common::chunk(9, 0, 1, 0)))
        .await
        .expect("refused at once");
    let Err(RequestError::Busy(msg)) = r else {
        panic!("{r:?}")
    };
    assert!(msg.contains("wait for the learner"), "{msg}");
    assert_eq!(h.stats().await.unwrap().inserts_refused_busy, 1);
    for w in waiting {
        w.abort();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stats_answer_while_a_long_replan_holds_the_memory() {
    let (h, _task) = hec_memory::spawn(
        ServiceConfig {
            memory: common::config(1000),
            ratio: 1.0,
            min_size: 1,
            slack: 1000,
            seed: 1,
            queue: 64,
            replan: Default::default(),
        },
        Box::new(|_| {
            Ok(Box::new(common::SlowFake(
                common::FakeTargets::new(1),
                Duration::from_secs(3),
            )))
        }),
    )
    .expect("memory");
    h.insert(common::chunk(1, 0, 4, 0)).await.unwrap();
    let replanner = h.clone();
    let replan = tokio::spawn(async move {
        replanner
            .set_targets(hec_core::agent::ParamSet::default())
            .await
    });
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(!replan.is_finished(), "the re-plan takes 3 s");
    let s = tokio::time::timeout(Duration::from_secs(2), h.stats())
        .await
        .expect("Stats waited for the whole re-plan")
        .unwrap();
    assert_eq!(
        s.size, 4,
        "everything acknowledged before the re-plan is counted"
    );
    assert!(!replan.is_finished());
    replan.await.unwrap().expect("the re-plan");
    assert_eq!(h.stats().await.unwrap().replans, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn inserts_and_samples_are_served_while_a_replan_runs_and_the_result_is_a_full_replans() {
    let config = ServiceConfig {
        memory: common::config(1000),
        ratio: 1.0,
        min_size: 1,
        slack: 1_000_000,
        seed: 1,
        queue: 64,
        replan: Default::default(),
    };
    // 700 stored transitions in pieces of 7 at 30 ms each: a re-plan of about 3 s.
    let (h, _task) = hec_memory::spawn(
        config.clone(),
        Box::new(|p| {
            Ok(Box::new(common::SlowFake(
                common::FakeTargets::new(p.version),
                Duration::from_millis(30),
            )))
        }),
    )
    .expect("memory");
    for traj in 0..35u64 {
        h.insert(common::chunk(traj, 0, 20, 0)).await.unwrap();
    }
    let replanner = h.clone();
    let replan = tokio::spawn(async move {
        replanner
            .set_targets(hec_core::agent::ParamSet {
                version: 5,
                ..Default::default()
            })
            .await
    });
    tokio::time::sleep(Duration::from_millis(200)).await;
    // While it runs: a new trajectory, a grown one, and samples, each answered in well under
    // the re-plan's time.
    let t0 = std::time::Instant::now();
    h.insert(common::chunk(100, 0, 10, 0)).await.unwrap();
    h.insert(common::chunk(3, 20, 10, 0)).await.unwrap();
    let batches = h.sample(16, 2).await.unwrap();
    assert_eq!(batches.len(), 2);
    assert!(
        t0.elapsed() < Duration::from_secs(1),
        "served in {:?}",
        t0.elapsed()
    );
    assert!(!replan.is_finished(), "the re-plan is still running");
    let stats = replan.await.unwrap().expect("the re-plan");
    assert_eq!(stats.transitions, 720);
    assert_eq!(stats.version, 5);

    // The same table re-planned in one go with the same nets: every planned value agrees.
    let mut reference = hec_memory::EpisodicMemory::new(config.memory).unwrap();
    for traj in 0..35u64 {
        reference
            .insert(&common::chunk(traj, 0, 20, 0), None)
            .unwrap();
    }
    reference
        .insert(&common::chunk(100, 0, 10, 0), None)
        .unwrap();
    reference
        .insert(&common::chunk(3, 20, 10, 0), None)
        .unwrap();
    reference.replan(&mut common::FakeTargets::new(5));
    for traj in (0..35u64).chain([100]) {
        let got = h.query(move |m| m.planned(traj)).await.unwrap();
        assert_eq!(got, reference.planned(traj), "trajectory {traj}");
        assert!(got.unwrap().iter().all(|s| s.planned_with == 5));
    }
}
