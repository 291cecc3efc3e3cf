//! `hec.v1.Params` over real gRPC on loopback: a subscriber that reads slowly skips versions.

use hec_core::agent::{NamedParams, ParamSet};
use hec_learner::grpc::{ParamTraffic, ParamsGrpc};
use hec_proto::v1 as pb;
use hec_proto::v1::params_client::ParamsClient;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::watch;

fn snapshot(version: u64) -> Arc<ParamSet> {
    // 1 MB a snapshot: far more than the transport buffers for one stream.
    Arc::new(ParamSet {
        version,
        nets: vec![NamedParams {
            name: "q".into(),
            params: vec![version as f32; 250_000],
        }],
    })
}

/// A subscriber that stops reading while the learner publishes 200 versions gets, when it
/// reads again, what the transport's flow-control window held (4 MiB: four 1 MB snapshots)
/// and then the newest: never the queue of the versions it missed. The learner counts the bytes it sent and the subscription while it is open.
#[tokio::test]
async fn a_slow_subscriber_gets_the_newest_version_not_a_queue() {
    let (tx, rx) = watch::channel(snapshot(1));
    let traffic = Arc::new(ParamTraffic::default());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(
                ParamsGrpc::new(rx)
                    .with_traffic(traffic.clone())
                    .into_server(),
            )
            .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
    );
    let channel = hec_proto::connect(format!("http://{addr}")).await.unwrap();
    let mut client = ParamsClient::new(channel).max_decoding_message_size(64 << 20);
    let mut stream = client
        .subscribe(pb::SubscribeRequest { after_version: 0 })
        .await
        .unwrap()
        .into_inner();
    let first = stream.message().await.unwrap().unwrap();
    assert_eq!(first.version, 1);
    assert_eq!(traffic.grpc_subscribers.load(Ordering::Relaxed), 1);
    for v in 2..=200 {
        tx.send_replace(snapshot(v));
        tokio::task::yield_now().await;
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    let mut seen = Vec::new();
    loop {
        let m = tokio::time::timeout(Duration::from_secs(10), stream.message())
            .await
            .expect("the newest version arrives")
            .unwrap()
            .unwrap();
        seen.push(m.version);
        if m.version == 200 {
            break;
        }
    }
    let window = hec_proto::STREAM_WINDOW as usize / 1_000_000;
    assert!(
        seen.len() <= window + 2,
        "versions received after the pause: {seen:?}"
    );
    assert!(seen.windows(2).all(|w| w[0] < w[1]), "{seen:?}");
    let sent = traffic.grpc_bytes.load(Ordering::Relaxed);
    let one = 1_000_000;
    assert!(
        sent >= one * (1 + seen.len() as u64) && sent <= one * (window as u64 + 4),
        "{sent} bytes counted for {} messages",
        1 + seen.len()
    );
    drop(stream);
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    while traffic.grpc_subscribers.load(Ordering::Relaxed) > 0 {
        assert!(
            tokio::time::Instant::now() < deadline,
            "the subscription stays counted"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}
