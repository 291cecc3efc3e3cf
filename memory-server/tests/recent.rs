//! The two ways of reading the newest transitions: an on-policy learner's `recent` waits for a
//! new transition and counts what it takes as consumed (actors may run the slack ahead of it);
//! a sampling learner's `peek_recent` answers at once and counts nothing. Neither changes
//! what Sample may draw. Neither loses a
//! transition it could not deliver.

use hec_core::trajectory::Chunk;
use hec_memory::{MemoryHandle, ServiceConfig};
use prost::Message;
use std::time::Duration;

mod common;

fn start() -> MemoryHandle {
    start_with(1)
}

fn start_with(min_size: usize) -> MemoryHandle {
    let (h, _task) = hec_memory::spawn(
        ServiceConfig {
            memory: common::config(1000),
            ratio: 1.0,
            min_size,
            slack: 1000,
            seed: 1,
            queue: 64,
            replan: Default::default(),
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
    // What an on-policy learner takes lets actors run on (the limiter's unit tests), and
    // leaves a sampling learner's steps as they were: a Recent drain never stalls Sample.
    for step in 0..3 {
        assert!(can_sample(&h).await, "sampled step {step}");
    }
    assert!(!can_sample(&h).await, "the limiter holds the fifth");
}

#[tokio::test]
async fn waiting_reads_are_all_served_in_order() {
    let h = start();
    let (a, b) = (h.clone(), h.clone());
    let first = tokio::spawn(async move { a.recent(4).await });
    tokio::time::sleep(Duration::from_millis(100)).await;
    let second = tokio::spawn(async move { b.recent(4).await });
    tokio::time::sleep(Duration::from_millis(100)).await;
    h.insert(common::chunk(3, 0, 4, 0)).await.unwrap();
    h.insert(common::chunk(4, 0, 4, 0)).await.unwrap();
    let first = first
        .await
        .unwrap()
        .expect("the first waiting read is served");
    let second = second.await.unwrap().expect("and so is the second");
    assert_eq!(first.obs_of(0), &[3.0, 0.0]);
    assert_eq!(second.obs_of(0), &[4.0, 0.0]);
    assert_eq!((first.len(), second.len()), (4, 4));
}

#[tokio::test]
async fn a_read_whose_caller_gave_up_takes_nothing() {
    let h = start();
    let reader = h.clone();
    let gone = tokio::spawn(async move { reader.recent(100).await });
    tokio::time::sleep(Duration::from_millis(100)).await;
    gone.abort();
    let _ = gone.await;
    h.insert(common::chunk(5, 0, 4, 0)).await.unwrap();
    let b = tokio::time::timeout(Duration::from_secs(5), h.recent(100))
        .await
        .expect("the next read gets what arrived")
        .unwrap();
    assert_eq!(b.len(), 4);
    assert_eq!(b.obs_of(0), &[5.0, 0.0]);
}

#[tokio::test]
async fn reading_the_warm_up_in_order_does_not_hold_samples_back() {
    // min_size 4: the first four inserts owe no samples; reading them must not count as
    // samples taken ahead.
    let h = start_with(4);
    h.insert(common::chunk(6, 0, 4, 0)).await.unwrap();
    assert_eq!(h.recent(100).await.unwrap().len(), 4);
    h.insert(common::chunk(6, 4, 2, 0)).await.unwrap();
    assert!(can_sample(&h).await, "the two new transitions owe samples");
    assert!(can_sample(&h).await);
    assert!(!can_sample(&h).await);
}

#[tokio::test]
async fn a_read_of_everything_is_cut_to_what_one_message_carries_and_loses_nothing() {
    // 1200-float observations: about 9.7 kB a transition, so 9000 of them (87 MB) are more
    // than one 64 MiB message.
    let (h, _task) = common::service(1200);
    let mut inserted = 0u32;
    for traj in 0..5u64 {
        let mut c = Chunk::new(traj, 0, 1200, 1);
        for step in 0..1800u32 {
            let mut obs = vec![0.0; 1200];
            obs[0] = traj as f32;
            obs[1] = step as f32;
            c.push(&obs, 0, &[0.0], 0.0, &obs, 0, 0b1111, 0, 1);
        }
        inserted += c.len() as u32;
        h.insert(c).await.unwrap();
    }
    let mut seen = 0u32;
    let mut replies = 0;
    while seen < inserted {
        let b = h.peek_recent(u32::MAX as usize).await.unwrap();
        assert!(
            !b.is_empty(),
            "{seen} of {inserted} delivered, then nothing"
        );
        let bytes = hec_proto::v1::Batch::from(b.clone()).encoded_len();
        assert!(
            bytes < hec_proto::MAX_MESSAGE_BYTES,
            "a reply of {bytes} bytes"
        );
        // In insertion order, continuing where the last reply stopped.
        assert_eq!(b.obs_of(0)[0] as u32 * 1800 + b.obs_of(0)[1] as u32, seen);
        seen += b.len() as u32;
        replies += 1;
    }
    assert_eq!(seen, inserted);
    assert!(replies >= 2, "one reply could not carry it all");
}
