//! The distributed mode end to end: `hec memory-server`, `hec learner` and three `hec actor`
//! processes (two over iceoryx2 shared memory, one over gRPC) on loopback, training Four
//! Rooms. Bounded in time; every process is killed when the test ends, whatever happens.

use hec_proto::v1::memory_client::MemoryClient;
use hec_proto::v1::{self as pb};
mod common;

use common::{free_port, spawn};
use std::process::Command;
use std::time::{Duration, Instant};

fn scrape(addr: &str) -> String {
    get(addr, "/metrics")
}

/// The whole response to `GET path` on `addr` (headers included).
fn get(addr: &str, path: &str) -> String {
    use std::io::{Read, Write};
    let mut tries = 0;
    let mut s = loop {
        match std::net::TcpStream::connect(addr) {
            Ok(s) => break s,
            Err(e) if tries < 50 => {
                tries += 1;
                let _ = e;
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => {
                let ss = Command::new("ss")
                    .arg("-ltn")
                    .output()
                    .map(|o| String::from_utf8_lossy(&o.stdout).into_owned());
                panic!("metrics on {addr}: {e}\n{ss:?}");
            }
        }
    };
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").as_bytes())
        .expect("request");
    let mut out = String::new();
    s.read_to_string(&mut out).expect("response");
    out
}

async fn stats(c: &mut MemoryClient<tonic::transport::Channel>) -> pb::StatsReply {
    c.stats(pb::StatsRequest {})
        .await
        .expect("stats")
        .into_inner()
}

/// Every stored trajectory, newest first.
async fn trajectories(
    c: &mut MemoryClient<tonic::transport::Channel>,
) -> Vec<pb::TrajectorySummary> {
    c.list_trajectories(pb::ListTrajectoriesRequest {
        page_size: 10_000,
        ..Default::default()
    })
    .await
    .expect("list")
    .into_inner()
    .trajectories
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
async fn memory_learner_and_actors_train_over_shm_and_grpc() {
    let (mp, lp) = (free_port(), free_port());
    let (mem_listen, params_listen) = (format!("127.0.0.1:{mp}"), format!("127.0.0.1:{lp}"));
    let (mem, params) = (
        format!("http://{mem_listen}"),
        format!("http://{params_listen}"),
    );
    let metrics: Vec<String> = (0..4)
        .map(|_| format!("127.0.0.1:{}", free_port()))
        .collect();
    // A namespace of this test's own, so that parallel runs never share shared memory.
    let ns = format!("e2e-{}-{mp}", std::process::id());
    let mut memory = spawn(&[
        "memory-server",
        "--listen",
        &mem_listen,
        "--metrics",
        &metrics[0],
        "--shm",
        "--shm-namespace",
        &ns,
    ]);
    let deadline = Instant::now() + Duration::from_secs(240);
    let mut c = loop {
        if let Ok(c) = MemoryClient::connect(mem.clone()).await {
            break c;
        }
        assert!(Instant::now() < deadline, "memory server did not come up");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let board = std::env::temp_dir().join(format!("hec-dist-tb-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&board);
    let _learner = spawn(&[
        "learner",
        "--memory",
        &mem,
        "--listen",
        &params_listen,
        "--metrics",
        &metrics[1],
        "--shm",
        "--shm-namespace",
        &ns,
        "--tensorboard",
        board.to_str().expect("utf-8"),
    ]);
    // Actor 1: shared memory both ways. Actor 2: chunks over shared memory, parameters over
    // gRPC. Actor 3: gRPC both ways.
    let mut actor_a = spawn(&[
        "actor",
        "--transport",
        "shm",
        "--shm-namespace",
        &ns,
        "--params",
        "shm",
        "--id",
        "1",
    ]);
    let _actor_b = spawn(&[
        "actor",
        "--transport",
        "shm",
        "--shm-namespace",
        &ns,
        "--params",
        &params,
        "--id",
        "2",
        "--metrics",
        &metrics[2],
    ]);
    let actor_board = board.with_extension("actors");
    let _ = std::fs::remove_dir_all(&actor_board);
    let _actor_c = spawn(&[
        "actor",
        "--transport",
        "grpc",
        "--memory",
        &mem,
        "--params",
        &params,
        "--id",
        "3",
        "--metrics",
        &metrics[3],
        "--tensorboard",
        actor_board.to_str().expect("utf-8"),
    ]);

    // The memory fills and the learner's targets re-plan it.
    let s = wait_for(&mut c, "a re-plan", deadline, |s| {
        s.replans >= 1 && s.size >= 1500
    })
    .await;
    assert!(s.trajectories >= 3);
    let version = hec::distributed::latest_version(&params)
        .await
        .expect("learner version");
    assert!(version > 0, "the learner's parameter version advances");

    // Every actor acts with a parameter version above 0 within the bound.
    for actor in [1u64, 2, 3] {
        loop {
            let newest = trajectories(&mut c)
                .await
                .into_iter()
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

    // Every process serves Prometheus metrics on its own port.
    for (addr, names) in [
        (
            &metrics[0],
            &[
                "hec_memory_size",
                "hec_memory_inserts_total",
                "hec_memory_replans_total",
                "hec_memory_shm_stored_total",
            ][..],
        ),
        (
            &metrics[1],
            &[
                "hec_learner_param_version",
                "hec_learner_param_bytes_sent_total",
                "hec_learner_param_subscribers",
                "hec_learner_param_bytes_per_subscriber_per_second",
                "hec_learner_update_seconds_total",
            ][..],
        ),
        (
            &metrics[2],
            &["hec_actor_chunks_acked_total", "hec_actor_param_version"][..],
        ),
        (
            &metrics[3],
            &["hec_actor_chunks_acked_total", "hec_actor_param_version"][..],
        ),
    ] {
        // Counters move as episodes end, so each is awaited within the deadline.
        for name in names {
            loop {
                let page = scrape(addr);
                assert!(page.starts_with("HTTP/1.1 200 OK"), "{page}");
                let value: f64 = page
                    .lines()
                    .find_map(|l| l.strip_prefix(&format!("{name} ")))
                    .unwrap_or_else(|| panic!("{name} missing from {addr}: {page}"))
                    .parse()
                    .expect("a number");
                if value > 0.0 {
                    break;
                }
                assert!(Instant::now() < deadline, "{name} = {value}");
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        }
    }

    // The dashboards: the page on `/`, its JSON on `/api/status` with the figures gRPC gives.
    for addr in [&metrics[0], &metrics[1]] {
        let page = get(addr, "/");
        assert!(page.starts_with("HTTP/1.1 200 OK"), "{page}");
        assert!(page.contains("text/html") && page.contains("id=\"memory-size\""));
    }
    let status = |addr: &str| -> serde_json::Value {
        let r = get(addr, "/api/status");
        let body = r.split_once("\r\n\r\n").expect("a body").1;
        serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {body}"))
    };
    let before = stats(&mut c).await;
    let mem_status = status(&metrics[0]);
    let after = stats(&mut c).await;
    let shown = mem_status["memory"]["size"].as_u64().expect("size");
    assert!(
        before.size <= shown && shown <= after.size,
        "{shown} vs {before:?} / {after:?}"
    );
    assert_eq!(mem_status["process"], "memory-server");
    assert!(!mem_status["top"].as_array().expect("top").is_empty());
    assert_eq!(mem_status["option_map"]["rows"], 13, "Four Rooms has a map");
    let visited: u64 = mem_status["option_map"]["cells"]
        .as_array()
        .expect("cells")
        .iter()
        .map(|c| {
            c[2].as_array()
                .unwrap()
                .iter()
                .map(|n| n.as_u64().unwrap())
                .sum::<u64>()
        })
        .sum();
    // Every stored transition is on the map (read just after the size).
    assert!(
        shown <= visited && visited <= after.size,
        "{visited} on the map, {shown} stored"
    );
    loop {
        let l = status(&metrics[1]);
        assert_eq!(l["process"], "learner");
        // Two gRPC subscribers (actors 2 and 3) and one over shared memory (actor 1).
        if l["learner"]["version"].as_u64() > Some(0)
            && l["actor_lag"].is_u64()
            && l["params"]["subscribers"].as_u64() == Some(3)
            && l["params"]["bytes_per_subscriber_per_s"].as_f64() > Some(0.0)
        {
            assert!(l["learner"]["value_loss"].is_f64(), "{l}");
            // A 136 KB Four Rooms version at most every 150 ms: under 1 MB/s per subscriber.
            assert!(
                l["params"]["bytes_per_subscriber_per_s"].as_f64() <= Some(1.0e6),
                "{l}"
            );
            assert!(l["memory"]["size"].as_u64() > Some(0), "{l}");
            break;
        }
        assert!(Instant::now() < deadline, "the learner's dashboard: {l}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }

    // Kill one shared-memory actor mid-episode: the others go on, and the memory stays
    // consistent.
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

    // Restart the memory server on the same address: the actor and the learner reconnect,
    // the new memory fills and training resumes.
    let _ = memory.0.kill();
    let _ = memory.0.wait();
    let _memory2 = spawn(&[
        "memory-server",
        "--listen",
        &mem_listen,
        "--shm",
        "--shm-namespace",
        &ns,
    ]);
    let mut c = loop {
        if let Ok(c) = MemoryClient::connect(mem.clone()).await {
            break c;
        }
        assert!(
            Instant::now() < deadline,
            "restarted memory server did not come up"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    wait_for(&mut c, "the restarted memory to fill", deadline, |s| {
        s.size >= 1200 && s.samples > 0
    })
    .await;
    // Both surviving transports came back: trajectories of the shm actor and of the gRPC
    // actor reach the new memory.
    for actor in [2u64, 3] {
        loop {
            if trajectories(&mut c)
                .await
                .iter()
                .any(|t| t.id >> 40 == actor)
            {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "actor {actor} did not reconnect to the restarted memory"
            );
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }
    loop {
        let v = hec::distributed::latest_version(&params)
            .await
            .expect("learner version");
        if v > v2 {
            break;
        }
        assert!(Instant::now() < deadline, "the learner did not resume");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    // The learner's TensorBoard log: its version every 5 s, rising, at its step count (the
    // newest published version: at most train.publish_interval_ms old), with the actors' lag
    // and each timescale's loss beside it.
    // Written every 5 s: the run may still be inside its first period here.
    let versions = loop {
        let v = scalars(&board, "params/version");
        if v.iter().any(|&(_, v)| v > 0.0) && !scalars(&board, "actors/lag").is_empty() {
            break v;
        }
        assert!(
            Instant::now() < deadline,
            "the learner's TensorBoard log: {v:?}"
        );
        tokio::time::sleep(Duration::from_millis(500)).await;
    };
    assert!(
        versions.windows(2).all(|w| w[0].1 <= w[1].1),
        "{versions:?}"
    );
    assert!(versions.iter().all(|&(s, v)| v <= s as f64), "{versions:?}");
    for tag in [
        "actors/lag",
        "loss/value",
        "loss/policy",
        "loss/termination",
        "memory/size",
    ] {
        let s = scalars(&board, tag);
        assert!(
            !s.is_empty() && s.iter().all(|p| p.1.is_finite()),
            "{tag}: {s:?}"
        );
    }
    let _ = std::fs::remove_dir_all(&board);
    // The gRPC actor's: one return and length per episode, at its rising step count.
    let lengths = scalars(&actor_board.join("actor-3"), "episode/length");
    assert!(lengths.len() >= 2, "{lengths:?}");
    let mut at = 0i64;
    for &(step, length) in &lengths {
        at += length as i64;
        assert_eq!(step, at, "{lengths:?}");
    }
    assert_eq!(
        scalars(&actor_board.join("actor-3"), "episode/return").len(),
        lengths.len()
    );
    let _ = std::fs::remove_dir_all(&actor_board);
}

/// `(step, value)` of `tag` from every event file under `dir`, read with our own reader.
fn scalars(dir: &std::path::Path, tag: &str) -> Vec<(i64, f64)> {
    use prost::Message;
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).expect("tensorboard dir") {
        let bytes = std::fs::read(entry.expect("entry").path()).expect("event file");
        for r in hec::tensorboard::read_records(&bytes).expect("records") {
            let e = hec::tensorboard::Event::decode(r.as_slice()).expect("event");
            for v in e.summary.iter().flat_map(|s| &s.value) {
                if v.tag == tag {
                    out.push((e.step, f64::from(v.simple_value.expect("scalar"))));
                }
            }
        }
    }
    out
}

/// Continuous control through the service: the point maze with OptionEM (2 options), the
/// memory server planning with the continuous bootstrap, a shared-memory actor and a gRPC
/// actor. Settings come from one TOML (its env.name picks the environment for every
/// process); nothing in the service assumes discrete actions.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn continuous_optionem_trains_the_point_maze_through_the_service() {
    let (mp, lp) = (free_port(), free_port());
    let (mem_listen, params_listen) = (format!("127.0.0.1:{mp}"), format!("127.0.0.1:{lp}"));
    let (mem, params) = (
        format!("http://{mem_listen}"),
        format!("http://{params_listen}"),
    );
    let ns = format!("e2e-cont-{}-{mp}", std::process::id());
    let dir = std::env::temp_dir().join(format!("hec-cont-{}-{mp}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let config = dir.join("maze.toml");
    std::fs::write(
        &config,
        "[env]\nname = \"point-umaze\"\n[env.point_maze]\nmax_steps = 200\n\
         [algo]\noptions = 2\nhidden = [32, 32]\nbatch_size = 32\n\
         [train]\nlearning_starts = 400\nmemory_capacity = 20000\n",
    )
    .expect("config");
    let config = config.to_str().expect("utf-8").to_string();
    let _memory = spawn(&[
        "memory-server",
        "--config",
        &config,
        "--listen",
        &mem_listen,
        "--shm",
        "--shm-namespace",
        &ns,
    ]);
    let deadline = Instant::now() + Duration::from_secs(180);
    let mut c = loop {
        if let Ok(c) = MemoryClient::connect(mem.clone()).await {
            break c;
        }
        assert!(Instant::now() < deadline, "memory server did not come up");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let _learner = spawn(&[
        "learner",
        "--config",
        &config,
        "--memory",
        &mem,
        "--listen",
        &params_listen,
    ]);
    let _shm_actor = spawn(&[
        "actor",
        "--config",
        &config,
        "--transport",
        "shm",
        "--shm-namespace",
        &ns,
        "--params",
        &params,
        "--id",
        "7",
    ]);
    let _grpc_actor = spawn(&[
        "actor", "--config", &config, "--memory", &mem, "--params", &params, "--id", "8",
    ]);
    let s = wait_for(&mut c, "a re-plan of the maze", deadline, |s| {
        s.replans >= 1 && s.size >= 1000
    })
    .await;
    assert_eq!(s.option_usage.len(), 2, "two options");
    for actor in [7u64, 8] {
        loop {
            let newest = trajectories(&mut c)
                .await
                .into_iter()
                .find(|t| t.id >> 40 == actor)
                .map(|t| t.id);
            if let Some(id) = newest {
                let t = c
                    .get_trajectory(pb::GetTrajectoryRequest { id })
                    .await
                    .expect("get")
                    .into_inner();
                let steps = hec_core::trajectory::Chunk::try_from(t.steps.expect("steps"))
                    .expect("a valid chunk");
                assert_eq!(steps.action_dim, 2);
                // Continuous actions inside the box, and planned returns for every step.
                for a in steps.actions.chunks(2) {
                    assert!(a[0].abs() <= 1.0 && a[1].abs() <= 0.25, "{a:?}");
                }
                assert!(steps.actions.iter().any(|a| a.fract() != 0.0));
                assert_eq!(t.r1.len(), steps.len());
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
    let _ = std::fs::remove_dir_all(&dir);
}
