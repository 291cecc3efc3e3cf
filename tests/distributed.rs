//! The distributed mode end to end: `hec memory-server`, `hec learner` and two gRPC
//! `hec actor` processes on loopback, training Four Rooms. Bounded in time; every process is
//! killed when the test ends, whatever happens.

use hec_proto::v1::memory_client::MemoryClient;
use hec_proto::v1::{self as pb};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .expect("bind")
        .local_addr()
        .expect("addr")
        .port()
}

fn spawn(args: &[&str]) -> Proc {
    Proc(
        Command::new(env!("CARGO_BIN_EXE_hec"))
            .args(args)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("hec starts"),
    )
}

async fn stats(c: &mut MemoryClient<tonic::transport::Channel>) -> pb::StatsReply {
    c.stats(pb::StatsRequest {})
        .await
        .expect("stats")
        .into_inner()
}

async fn wait_for<F: FnMut(&pb::StatsReply) -> bool>(
    c: &mut MemoryClient<tonic::transport::Channel>,
    what: &str,
    deadline: Instant,
    mut ok: F,
) -> pb::StatsReply {
    loop {
        let s = stats(c).await;
        if ok(&s) {
            return s;
        }
        assert!(
            Instant::now() < deadline,
            "timed out waiting for {what}: {s:?}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn memory_learner_and_actors_train_over_grpc() {
    let (mp, lp) = (free_port(), free_port());
    let (mem_listen, params_listen) = (format!("127.0.0.1:{mp}"), format!("127.0.0.1:{lp}"));
    let (mem, params) = (
        format!("http://{mem_listen}"),
        format!("http://{params_listen}"),
    );
    let _memory = spawn(&["memory-server", "--listen", &mem_listen]);
    let deadline = Instant::now() + Duration::from_secs(240);
    let mut c = loop {
        if let Ok(c) = MemoryClient::connect(mem.clone()).await {
            break c;
        }
        assert!(Instant::now() < deadline, "memory server did not come up");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let _learner = spawn(&["learner", "--memory", &mem, "--listen", &params_listen]);
    let mut actor_a = spawn(&[
        "actor",
        "--transport",
        "grpc",
        "--memory",
        &mem,
        "--params",
        &params,
        "--id",
        "1",
    ]);
    let _actor_b = spawn(&[
        "actor",
        "--transport",
        "grpc",
        "--memory",
        &mem,
        "--params",
        &params,
        "--id",
        "2",
    ]);

    // The memory fills and the learner's targets re-plan it.
    let s = wait_for(&mut c, "a re-plan", deadline, |s| {
        s.replans >= 1 && s.size >= 1500
    })
    .await;
    assert!(s.trajectories >= 2);
    let version = hec::distributed::latest_version(&params)
        .await
        .expect("learner version");
    assert!(version > 0, "the learner's parameter version advances");

    // Both actors act with a parameter version above 0 within the bound.
    for actor in [1u64, 2] {
        loop {
            let list = c
                .list_trajectories(pb::ListTrajectoriesRequest {
                    page_size: 10_000,
                    ..Default::default()
                })
                .await
                .expect("list")
                .into_inner();
            let newest = list
                .trajectories
                .iter()
                .find(|t| t.id >> 40 == actor)
                .map(|t| t.id);
            if let Some(id) = newest {
                let t = c
                    .get_trajectory(pb::GetTrajectoryRequest { id })
                    .await
                    .expect("get")
                    .into_inner();
                let steps = t.steps.expect("steps");
                if steps.versions.iter().any(|&v| v > 0) {
                    break;
                }
            }
            assert!(
                Instant::now() < deadline,
                "actor {actor} never acted with learned parameters"
            );
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }

    // Kill one actor mid-episode: the other goes on, and the memory stays consistent.
    let _ = actor_a.0.kill();
    let _ = actor_a.0.wait();
    let before = stats(&mut c).await;
    let after = wait_for(&mut c, "the remaining actor", deadline, |s| {
        s.inserted > before.inserted + 200
    })
    .await;
    assert!(after.size <= after.capacity);
    let v2 = hec::distributed::latest_version(&params)
        .await
        .expect("learner version");
    assert!(v2 > version, "training goes on after an actor dies");
}
