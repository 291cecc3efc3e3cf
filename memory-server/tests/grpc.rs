//! The memory over real gRPC on loopback: health, reflection, push and read back, validation
//! statuses that leave the memory unchanged, queries, sampling, messages above 4 MiB.
#![cfg(feature = "server")]

use hec_core::trajectory::{Chunk, OPTION_START, TERMINAL};
use hec_memory::grpc;
use hec_proto::v1::memory_client::MemoryClient;
use hec_proto::v1::{self as pb};
use tokio::net::TcpListener;
use tonic::transport::Channel;
use tonic::Code;

mod common;

async fn start(obs_dim: usize) -> (String, tokio::sync::oneshot::Sender<()>) {
    let (handle, _task) = common::service(obs_dim);
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = format!("http://{}", listener.local_addr().expect("addr"));
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(grpc::serve(handle, listener, async {
        let _ = stopped.await;
    }));
    (addr, stop)
}

async fn client(addr: &str) -> MemoryClient<Channel> {
    for _ in 0..50 {
        if let Ok(c) = MemoryClient::connect(addr.to_string()).await {
            return c
                .max_decoding_message_size(grpc::MAX_MESSAGE_BYTES)
                .max_encoding_message_size(grpc::MAX_MESSAGE_BYTES);
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    panic!("server at {addr} did not come up");
}

/// A trajectory of `n` steps whose observations encode (trajectory, step).
fn episode(id: u64, n: usize, obs_dim: usize, reward_at_end: f32) -> Chunk {
    let mut c = Chunk::new(id, 0, obs_dim, 1);
    for t in 0..n {
        let mut obs = vec![0.0; obs_dim];
        obs[0] = id as f32;
        obs[1] = t as f32;
        let mut next = obs.clone();
        next[1] += 1.0;
        let last = t + 1 == n;
        let flags = if t == 0 { OPTION_START } else { 0 } | if last { TERMINAL } else { 0 };
        c.push(
            &obs,
            (id % 4) as u32,
            &[(t % 4) as f32],
            if last { reward_at_end } else { 0.0 },
            &next,
            (id % 4) as u32,
            0b1111,
            flags,
            1,
        );
    }
    c
}

#[tokio::test]
async fn health_and_reflection_list_every_service() {
    let (addr, _stop) = start(4).await;
    let _ = client(&addr).await;
    let channel = Channel::from_shared(addr.clone())
        .expect("uri")
        .connect()
        .await
        .expect("connect");
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
    let reply = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: "hec.v1.Memory".into(),
        })
        .await
        .expect("health check")
        .into_inner();
    assert_eq!(
        reply.status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );

    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    let mut reflection = ServerReflectionClient::new(channel.clone());
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut stream = reflection
        .server_reflection_info(tokio_stream::iter(vec![req]))
        .await
        .expect("reflection")
        .into_inner();
    let resp = stream.message().await.expect("reply").expect("one reply");
    let Some(MessageResponse::ListServicesResponse(list)) = resp.message_response else {
        panic!("unexpected reflection reply {resp:?}");
    };
    let mut names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    names.sort();
    let mut want: Vec<String> = grpc::SERVED.iter().map(|s| s.to_string()).collect();
    want.sort();
    // Exactly what is served: not hec.v1.Params, which is in the same proto file.
    assert_eq!(names, want);

    // The older v1alpha protocol (grpcio-reflection, older grpcurl) lists the same, and
    // describes the memory's service.
    use tonic_reflection::pb::v1alpha::server_reflection_client::ServerReflectionClient as Alpha;
    use tonic_reflection::pb::v1alpha::server_reflection_request::MessageRequest as AlphaReq;
    use tonic_reflection::pb::v1alpha::server_reflection_response::MessageResponse as AlphaResp;
    let mut alpha = Alpha::new(channel);
    let reqs = vec![
        tonic_reflection::pb::v1alpha::ServerReflectionRequest {
            host: String::new(),
            message_request: Some(AlphaReq::ListServices(String::new())),
        },
        tonic_reflection::pb::v1alpha::ServerReflectionRequest {
            host: String::new(),
            message_request: Some(AlphaReq::FileContainingSymbol("hec.v1.Memory".into())),
        },
    ];
    let mut stream = alpha
        .server_reflection_info(tokio_stream::iter(reqs))
        .await
        .expect("v1alpha reflection")
        .into_inner();
    let resp = stream.message().await.expect("reply").expect("a list");
    let Some(AlphaResp::ListServicesResponse(list)) = resp.message_response else {
        panic!("unexpected v1alpha reply {resp:?}");
    };
    let mut alpha_names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    alpha_names.sort();
    assert_eq!(alpha_names, want);
    let resp = stream.message().await.expect("reply").expect("a file");
    let Some(AlphaResp::FileDescriptorResponse(files)) = resp.message_response else {
        panic!("unexpected v1alpha reply {resp:?}");
    };
    assert!(!files.file_descriptor_proto.is_empty());
}

#[tokio::test]
async fn pushed_trajectories_read_back_and_bad_chunks_change_nothing() {
    let (addr, _stop) = start(4).await;
    let mut c = client(&addr).await;
    let chunks: Vec<pb::Chunk> = (1..=3u64)
        .map(|id| episode(id, 5 + id as usize, 4, id as f32).into())
        .collect();
    let mut acks = c
        .push(tokio_stream::iter(chunks.clone()))
        .await
        .expect("push")
        .into_inner();
    let mut n = 0;
    while let Some(a) = acks.message().await.expect("ack") {
        n += 1;
        assert_eq!(a.stored as usize, 5 + a.trajectory as usize);
    }
    assert_eq!(n, 3);

    // A trajectory pushed is the one read back, with its planned returns.
    let t = c
        .get_trajectory(pb::GetTrajectoryRequest { id: 2 })
        .await
        .expect("get")
        .into_inner();
    assert_eq!(
        Chunk::try_from(t.steps.clone().expect("steps")).expect("well-formed"),
        Chunk::try_from(chunks[1].clone()).expect("well-formed")
    );
    assert_eq!(t.r1.len(), 7);
    assert!(t.finished);
    assert!(
        (t.r1[6] - 2.0).abs() < 1e-6,
        "terminal step's return is its reward"
    );
    let missing = c
        .get_trajectory(pb::GetTrajectoryRequest { id: 99 })
        .await
        .unwrap_err();
    assert_eq!(missing.code(), Code::NotFound);

    let before = c
        .stats(pb::StatsRequest {})
        .await
        .expect("stats")
        .into_inner();
    assert_eq!(before.size, 6 + 7 + 8);
    assert_eq!(before.trajectories, 3);

    let mut bad: Vec<(pb::Chunk, Code, &str)> = Vec::new();
    let mut nan = episode(10, 3, 4, 1.0);
    nan.rewards[1] = f32::NAN;
    bad.push((nan.into(), Code::InvalidArgument, "reward"));
    let mut ragged = pb::Chunk::from(episode(15, 3, 4, 1.0));
    ragged.next_obs.truncate(ragged.next_obs.len() - 1);
    bad.push((ragged, Code::InvalidArgument, "next_obs"));
    let mut dims = pb::Chunk::from(episode(11, 3, 4, 1.0));
    dims.obs_dim = 5;
    bad.push((dims, Code::InvalidArgument, "obs"));
    let mut option = pb::Chunk::from(episode(12, 3, 4, 1.0));
    option.options[0] = 9;
    bad.push((option, Code::InvalidArgument, "option"));
    let mut empty = pb::Chunk::from(episode(13, 3, 4, 1.0));
    empty.rewards.clear();
    empty.obs.clear();
    empty.next_obs.clear();
    empty.actions.clear();
    empty.options.clear();
    empty.next_options.clear();
    empty.next_masks.clear();
    empty.flags.clear();
    empty.versions.clear();
    bad.push((empty, Code::InvalidArgument, "no step"));
    let mut unknown = pb::Chunk::from(episode(14, 3, 4, 1.0));
    unknown.first_step = 5;
    bad.push((unknown, Code::FailedPrecondition, "14"));
    // A chunk over stored steps that differs from them (another final reward) is a conflict.
    let replay = pb::Chunk::from(episode(2, 7, 4, 3.0));
    bad.push((replay, Code::FailedPrecondition, "2"));
    for (chunk, code, word) in bad {
        let e = c.insert(chunk).await.unwrap_err();
        assert_eq!(e.code(), code, "{}", e.message());
        assert!(
            e.message().to_lowercase().contains(word),
            "message `{}` should name `{word}`",
            e.message()
        );
        let after = c
            .stats(pb::StatsRequest {})
            .await
            .expect("stats")
            .into_inner();
        assert_eq!(
            (after.size, after.trajectories, after.inserted),
            (before.size, before.trajectories, before.inserted)
        );
    }
    // The same chunk sent again (its acknowledgement lost) is acknowledged as a duplicate,
    // with nothing stored twice, over Insert and over Push alike.
    let again = pb::Chunk::from(episode(2, 7, 4, 2.0));
    let ack = c
        .insert(again.clone())
        .await
        .expect("a duplicate")
        .into_inner();
    assert_eq!(ack.stored, 0);
    let mut acks = c
        .push(tokio_stream::iter(vec![again]))
        .await
        .expect("push")
        .into_inner();
    assert_eq!(acks.message().await.expect("ack").expect("one").stored, 0);
    let after = c
        .stats(pb::StatsRequest {})
        .await
        .expect("stats")
        .into_inner();
    assert_eq!(
        (after.size, after.inserted),
        (before.size, before.inserted),
        "a duplicate stores nothing"
    );
    // On the stream a bad chunk ends it with its status; what came before it is stored.
    let mut nan = episode(21, 3, 4, 1.0);
    nan.obs[0] = f32::INFINITY;
    let nan = pb::Chunk::from(nan);
    let mut acks = c
        .push(tokio_stream::iter(vec![episode(20, 2, 4, 0.0).into(), nan]))
        .await
        .expect("push")
        .into_inner();
    assert!(acks.message().await.expect("first ack").is_some());
    let e = acks.message().await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    let after = c
        .stats(pb::StatsRequest {})
        .await
        .expect("stats")
        .into_inner();
    assert_eq!(after.size, before.size + 2);

    // Queries.
    let top = c
        .top_k(pb::TopKRequest { k: 2 })
        .await
        .expect("top-k")
        .into_inner();
    let ids: Vec<u64> = top.trajectories.iter().map(|t| t.id).collect();
    assert_eq!(ids, vec![3, 2]);
    let page = c
        .list_trajectories(pb::ListTrajectoriesRequest {
            page_size: 2,
            ..Default::default()
        })
        .await
        .expect("list")
        .into_inner();
    assert_eq!(page.trajectories.len(), 2);
    assert_eq!(page.trajectories[0].id, 20, "newest first");
    let rest = c
        .list_trajectories(pb::ListTrajectoriesRequest {
            page_size: 2,
            page_token: page.next_page_token.clone(),
            ..Default::default()
        })
        .await
        .expect("list")
        .into_inner();
    assert_eq!(rest.trajectories.len(), 2);
    assert!(rest.next_page_token.is_empty());
    // A token past the end, up to the largest number, is an empty last page: never a token
    // that starts the listing over.
    for token in [u64::MAX.to_string(), (u64::MAX - 1).to_string(), "5".into()] {
        let past = c
            .list_trajectories(pb::ListTrajectoriesRequest {
                page_size: 2,
                page_token: token.clone(),
                ..Default::default()
            })
            .await
            .expect("list past the end")
            .into_inner();
        assert!(past.trajectories.is_empty(), "{token}");
        assert!(past.next_page_token.is_empty(), "{token}: {past:?}");
    }
    // A bad token's error names it without echoing a megabyte back.
    // (Half a megabyte: a query message of a megabyte or more is refused before any handler
    // sees it, RESOURCE_EXHAUSTED.)
    let huge = "x".repeat(1 << 19);
    let e = c
        .list_trajectories(pb::ListTrajectoriesRequest {
            page_token: huge,
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().len() < 200, "{} bytes", e.message().len());
    let e = c
        .list_trajectories(pb::ListTrajectoriesRequest {
            page_token: "x".repeat(1 << 20),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted);
    assert!(e.message().len() < 200, "{} bytes", e.message().len());
    let opt1 = c
        .list_trajectories(pb::ListTrajectoriesRequest {
            option: Some(1),
            ..Default::default()
        })
        .await
        .expect("list")
        .into_inner();
    assert_eq!(
        opt1.trajectories.iter().map(|t| t.id).collect::<Vec<_>>(),
        vec![1]
    );
    let rich = c
        .list_trajectories(pb::ListTrajectoriesRequest {
            min_reward: Some(1.5),
            ..Default::default()
        })
        .await
        .expect("list")
        .into_inner();
    assert_eq!(rich.trajectories.len(), 2);
    let near = c
        .nearest(pb::NearestRequest {
            obs: vec![3.0, 4.0, 0.0, 0.0],
            k: 3,
        })
        .await
        .expect("nearest")
        .into_inner();
    assert_eq!(
        (near.transitions[0].trajectory, near.transitions[0].step),
        (3, 4)
    );
    assert_eq!(near.transitions[0].distance, 0.0);
    assert_eq!(near.transitions.len(), 3);
    let e = c
        .nearest(pb::NearestRequest {
            obs: vec![1.0],
            k: 1,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);

    // Sampling carries both twins' returns.
    let s = c
        .sample(pb::SampleRequest {
            recent_max: 0,
            batch_size: 16,
            batches: 2,
        })
        .await
        .expect("sample")
        .into_inner();
    assert_eq!(s.batches.len(), 2);
    let b = hec_core::trajectory::Batch::try_from(s.batches[0].clone()).expect("well-formed");
    assert_eq!(b.r1.len(), 16);
    assert_eq!(b.obs.len(), 16 * 4);
    let e = c
        .sample(pb::SampleRequest {
            recent_max: 0,
            batch_size: 0,
            batches: 1,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
}

#[tokio::test]
async fn chunks_above_grpc_default_limit_are_accepted() {
    let (addr, _stop) = start(1200).await;
    let mut c = client(&addr).await;
    // 1200 floats × 2 (obs, next_obs) × 1000 steps × 4 bytes ≈ 9.6 MB > 4 MiB.
    let chunk: pb::Chunk = episode(1, 1000, 1200, 1.0).into();
    let ack = c.insert(chunk).await.expect("large insert").into_inner();
    assert_eq!(ack.stored, 1000);
    let s = c
        .sample(pb::SampleRequest {
            recent_max: 0,
            batch_size: 1000,
            batches: 1,
        })
        .await
        .expect("large sample")
        .into_inner();
    assert_eq!(s.batches[0].obs.len(), 1000 * 1200 * 4);
    // A sample whose reply could not be sent is refused before it is built, on both calls.
    let huge = pb::SampleRequest {
        recent_max: 0,
        batch_size: 65_536,
        batches: 16,
    };
    let started = std::time::Instant::now();
    let e = c.sample(huge).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e}");
    assert!(e.message().contains("message limit"), "{e}");
    let e = c.sample_stream(huge).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e}");
    assert!(
        started.elapsed() < std::time::Duration::from_secs(2),
        "refused without building"
    );
    // Just under the limit still works: 6000 × 9.7 kB ≈ 58 MB.
    let s = c
        .sample(pb::SampleRequest {
            recent_max: 0,
            batch_size: 6000,
            batches: 1,
        })
        .await
        .expect("a reply under the limit")
        .into_inner();
    assert_eq!(s.batches[0].rewards.len(), 6000 * 4);
}

#[tokio::test]
async fn batched_pushes_store_in_order_and_stop_at_the_first_bad_chunk() {
    let (addr, _stop) = start(4).await;
    let mut c = client(&addr).await;
    let batch = |ids: &[u64]| pb::ChunkBatch {
        chunks: ids
            .iter()
            .map(|&id| episode(id, 3 + id as usize, 4, id as f32).into())
            .collect(),
    };
    // Two batches: one acknowledgement each, listing its chunks in order.
    let mut acks = c
        .push_batch(tokio_stream::iter(vec![batch(&[1, 2, 3]), batch(&[4])]))
        .await
        .expect("push")
        .into_inner();
    let first = acks.message().await.expect("ack").expect("one");
    let got: Vec<(u64, u32)> = first
        .acks
        .iter()
        .map(|a| (a.trajectory, a.stored))
        .collect();
    assert_eq!(got, vec![(1, 4), (2, 5), (3, 6)]);
    assert_eq!(first.acks[2].size, 4 + 5 + 6);
    let second = acks.message().await.expect("ack").expect("two");
    assert_eq!(second.acks.len(), 1);
    assert_eq!(second.acks[0].size, 4 + 5 + 6 + 7);
    assert!(acks.message().await.expect("end").is_none());
    // Stored as pushed one by one: the trajectory reads back whole.
    let t = c
        .get_trajectory(pb::GetTrajectoryRequest { id: 2 })
        .await
        .expect("get")
        .into_inner();
    assert_eq!(
        Chunk::try_from(t.steps.expect("steps")).expect("well-formed"),
        episode(2, 5, 4, 2.0)
    );
    // A bad chunk in the middle: the ones before it are acknowledged, then its status ends the
    // stream, and neither it nor the ones after it are stored.
    let mut bad = batch(&[5, 6, 7]);
    let mut nan = episode(6, 9, 4, 6.0);
    nan.rewards[2] = f32::NAN;
    bad.chunks[1] = nan.into();
    let mut acks = c
        .push_batch(tokio_stream::iter(vec![bad]))
        .await
        .expect("push")
        .into_inner();
    let partial = acks
        .message()
        .await
        .expect("ack")
        .expect("the first chunk's");
    assert_eq!(partial.acks.len(), 1);
    assert_eq!(partial.acks[0].trajectory, 5);
    let e = acks.message().await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e}");
    let stats = c
        .stats(pb::StatsRequest {})
        .await
        .expect("stats")
        .into_inner();
    assert_eq!(stats.size, 4 + 5 + 6 + 7 + 8);
    assert_eq!(stats.trajectories, 5);
    // An empty batch is refused with a clear error.
    let mut acks = c
        .push_batch(tokio_stream::iter(vec![pb::ChunkBatch { chunks: vec![] }]))
        .await
        .expect("push")
        .into_inner();
    let e = acks.message().await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("at least one chunk"), "{e}");
}
