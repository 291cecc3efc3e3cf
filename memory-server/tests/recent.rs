//! The two ways of reading the newest transitions: an on-policy learner's `recent` waits for a
//! new transition and counts what it takes against the rate limiter; a sampling learner's
//! `peek_recent` answers at once and leaves the limiter to its samples.

use hec_memory::{MemoryHandle, ServiceConfig};
use std::time::Duration;

mod common;

fn start() -> MemoryHandle {
    let (h, _task) = hec_memory::spawn(
        ServiceConfig {
            memory: common::config(1000),
            ratio: 1.0,
            min_size: 1,
            slack: 1000,
            seed: 1,
            queue: 64,
        },
        Box::new(|_| Err("no target nets here".into())),
    )
    .expect("memory");
    h
}

/// Whether a sampled learner step is served within a short wait.
async fn can_sample(h: &MemoryHandle) -> bool {
    tokio::time::timeout(Duration::from_millis(300), h.sample(2, 1))
        .await
        .is_ok()
}

#[tokio::test]
async fn peeks_answer_at_once_and_leave_the_rate_limiter_to_the_samples() {
    let h = start();
    let none = tokio::time::timeout(Duration::from_secs(5), h.peek_recent(100))
        .await
        .expect("a peek does not wait")
        .unwrap();
    assert!(none.is_empty());
    h.insert(common::chunk(1, 0, 4, 0)).await.unwrap();
    let b = h.peek_recent(100).await.unwrap();
    assert_eq!(b.len(), 4);
    assert_eq!(b.obs_of(0), &[1.0, 0.0]);
    assert!(h.peek_recent(100).await.unwrap().is_empty(), "taken once");
    // Ratio 1: the 4 transitions still owe 3 sampled steps (the first one filled min_size and
    // owes none), and no more.
    for step in 0..3 {
        assert!(can_sample(&h).await, "sampled step {step}");
    }
    assert!(!can_sample(&h).await, "the limiter holds the fifth");
}

#[tokio::test]
async fn an_on_policy_read_waits_and_counts_as_consumed() {
    let h = start();
    let reader = h.clone();
    let mut read = tokio::spawn(async move { reader.recent(100).await });
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(!read.is_finished(), "waits for a new transition");
    h.insert(common::chunk(2, 0, 4, 0)).await.unwrap();
    let got = tokio::time::timeout(Duration::from_secs(5), &mut read)
        .await
        .expect("served once a transition is in")
        .unwrap()
        .unwrap();
    assert_eq!(got.len(), 4);
    assert!(
        !can_sample(&h).await,
        "consumed in order: nothing owed to samples"
    );
}
