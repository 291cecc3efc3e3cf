//! The memory over iceoryx2 shared memory: chunks pushed by a real client are stored and read
//! back, and refusals carry the gRPC status the same chunk gets over gRPC and store nothing.
#![cfg(feature = "shm")]

use hec_core::trajectory::{Chunk, OPTION_START, TERMINAL};
use hec_proto::shm::{ChunkClient, Names, Outcome};
use hec_proto::v1 as pb;
use std::time::{Duration, Instant};
use tonic::Code;

mod common;

fn episode(id: u64, first: u32, n: usize, last_is_terminal: bool) -> Chunk {
    let mut c = Chunk::new(id, first, 3, 1);
    for t in 0..n {
        let step = first as f32 + t as f32;
        let obs = [id as f32, step, 0.0];
        let next = [id as f32, step + 1.0, 0.0];
        let last = last_is_terminal && t + 1 == n;
        let flags = if first == 0 && t == 0 {
            OPTION_START
        } else {
            0
        } | if last { TERMINAL } else { 0 };
        c.push(
            &obs,
            1,
            &[0.0],
            if last { 1.0 } else { 0.0 },
            &next,
            1,
            0b1111,
            flags,
            1,
        );
    }
    c
}

/// Sends one chunk and waits for its reply.
fn push(client: &mut ChunkClient<u64>, chunk: Chunk) -> pb::ShmReply {
    let wire: pb::Chunk = chunk.into();
    let deadline = Instant::now() + Duration::from_secs(10);
    while !client.send(&wire, wire.trajectory).expect("send") {
        assert!(Instant::now() < deadline, "no memory server connected");
        std::thread::sleep(Duration::from_millis(10));
    }
    loop {
        if let Some(o) = client.poll().expect("poll").pop() {
            match o {
                Outcome::Replied(_, r) => return r,
                Outcome::Lost(_) => panic!("the server went away"),
            }
        }
        assert!(Instant::now() < deadline, "no reply");
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn shm_chunks_are_stored_validated_and_read_back() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let (handle, _task) = rt.block_on(async { common::service(3) });
    let ns = format!("memtest-{}", std::process::id());
    let front =
        hec_memory::shm::serve(handle.clone(), &ns, 64, rt.handle().clone()).expect("serve");
    let mut client = ChunkClient::<u64>::open(&Names::new(&ns).unwrap(), 1 << 16).expect("client");

    // A long episode in two pieces, stitched by the server.
    let r = push(&mut client, episode(1, 0, 30, false));
    assert_eq!(r.code, 0, "{}", r.message);
    assert_eq!(r.ack.unwrap().stored, 30);
    let r = push(&mut client, episode(1, 30, 20, true));
    assert_eq!(r.code, 0, "{}", r.message);
    let before = rt.block_on(handle.stats()).unwrap();
    assert_eq!(before.size, 50);
    assert_eq!(before.trajectories, 1);

    // Refusals: each with the status gRPC gives, and nothing stored.
    let mut nan = episode(2, 0, 5, true);
    nan.rewards[2] = f32::NAN;
    let mut bad_option = episode(3, 0, 5, true);
    bad_option.options[0] = 9;
    let mut wrong_dim = episode(4, 0, 5, true);
    wrong_dim.obs.pop();
    for (chunk, code, needle) in [
        (nan, Code::InvalidArgument, "reward"),
        (bad_option, Code::InvalidArgument, "option"),
        (wrong_dim, Code::InvalidArgument, "obs"),
        (episode(5, 40, 5, true), Code::FailedPrecondition, "5"),
        (episode(1, 50, 5, true), Code::FailedPrecondition, "1"),
    ] {
        let r = push(&mut client, chunk);
        assert_eq!(r.code, code as i32, "{}", r.message);
        assert!(
            r.message.contains(needle),
            "`{}` lacks `{needle}`",
            r.message
        );
    }
    let after = rt.block_on(handle.stats()).unwrap();
    assert_eq!(after.size, before.size);
    assert_eq!(after.inserted, before.inserted);

    // What was pushed is what is stored.
    let steps = rt
        .block_on(handle.query(|m| m.trajectory(1).map(|t| t.len())))
        .unwrap();
    assert_eq!(steps, Some(50));
    assert_eq!(
        front
            .counters
            .stored
            .load(std::sync::atomic::Ordering::Relaxed),
        2
    );
    assert_eq!(
        front
            .counters
            .rejected
            .load(std::sync::atomic::Ordering::Relaxed),
        5
    );
    front.stop().expect("clean stop");
}
