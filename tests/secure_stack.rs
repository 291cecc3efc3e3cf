//! The whole stack as real processes with tokens and TLS on: memory server and learner
//! requiring the write token and serving TLS, an actor presenting it, `hec query` with the
//! read token; a client without the token, and an actor with a wrong one, are turned away.

mod common;

use common::{free_port, spawn_logged};
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

fn certs(name: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("memory-server/tests/certs")
        .join(name)
        .to_string_lossy()
        .into_owned()
}

fn hec(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_hec"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("hec runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr),
    )
}

#[test]
fn a_stack_with_tokens_and_tls_trains_and_turns_strangers_away() {
    let deadline = Instant::now() + Duration::from_secs(120);
    let dir = std::env::temp_dir().join(format!("hec-secure-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (write, read, wrong) = (dir.join("token"), dir.join("read-token"), dir.join("wrong"));
    std::fs::write(&write, "write-secret-0123\n").unwrap();
    std::fs::write(&read, "read-secret-4567\n").unwrap();
    std::fs::write(&wrong, "not-the-token\n").unwrap();
    let (write, read, wrong) = (
        write.to_str().unwrap().to_string(),
        read.to_str().unwrap().to_string(),
        wrong.to_str().unwrap().to_string(),
    );
    let (ca, cert, key) = (certs("ca.pem"), certs("server.pem"), certs("server.key"));
    let (mp, lp) = (free_port(), free_port());
    let mem = format!("https://localhost:{mp}");
    let params = format!("https://localhost:{lp}");
    let server_flags = |extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        for s in [
            "--token-file",
            &write,
            "--read-token-file",
            &read,
            "--tls-cert",
            &cert,
            "--tls-key",
            &key,
            "--tls-ca",
            &ca,
        ] {
            v.push(s.to_string());
        }
        v
    };
    let memory_args = server_flags(&[
        "memory-server",
        "--listen",
        &format!("127.0.0.1:{mp}"),
        "--data-dir",
        dir.join("data").to_str().unwrap(),
    ]);
    let _memory = spawn_logged(
        &memory_args.iter().map(String::as_str).collect::<Vec<_>>(),
        Some(&dir.join("memory.log")),
    );
    let learner_args = server_flags(&[
        "learner",
        "--memory",
        &mem,
        "--listen",
        &format!("127.0.0.1:{lp}"),
    ]);
    let _learner = spawn_logged(
        &learner_args.iter().map(String::as_str).collect::<Vec<_>>(),
        Some(&dir.join("learner.log")),
    );
    let _actor = spawn_logged(
        &[
            "actor",
            "--memory",
            &mem,
            "--params",
            &params,
            "--token-file",
            &write,
            "--tls-ca",
            &ca,
        ],
        Some(&dir.join("actor.log")),
    );

    // The memory fills through TLS with the token; the read token sees it.
    let stats = loop {
        let (ok, out) = hec(&[
            "query",
            "--addr",
            &mem,
            "--read-token-file",
            &read,
            "--tls-ca",
            &ca,
            "stats",
        ]);
        if ok {
            let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap_or_default();
            if v["size"].as_u64().unwrap_or(0) > 500 && v["replans"].as_u64().unwrap_or(0) > 0 {
                break v;
            }
        }
        assert!(
            Instant::now() < deadline,
            "the secured memory never filled: {out}\n{}",
            std::fs::read_to_string(dir.join("memory.log")).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(300));
    };
    assert!(stats["size"].as_u64().unwrap() > 500);
    // No token: refused. Plaintext: refused. Health stays open over TLS.
    let (ok, out) = hec(&["query", "--addr", &mem, "--tls-ca", &ca, "stats"]);
    assert!(!ok && out.contains("authorization"), "{out}");
    let (ok, _) = hec(&[
        "query",
        "--addr",
        &format!("http://127.0.0.1:{mp}"),
        "--read-token-file",
        &read,
        "stats",
    ]);
    assert!(!ok, "plaintext to the TLS port must fail");
    let (ok, out) = hec(&["health", "--addr", &mem, "--tls-ca", &ca]);
    assert!(ok, "{out}");
    // An actor with a wrong token stops with a message that says why.
    let (ok, out) = hec(&[
        "actor",
        "--memory",
        &mem,
        "--params",
        &params,
        "--token-file",
        &wrong,
        "--tls-ca",
        &ca,
        "--episodes",
        "3",
    ]);
    assert!(!ok, "an actor with a wrong token must fail");
    assert!(out.contains("refused this actor's token"), "{out}");
    // A wrong token cannot read either.
    let (ok, out) = hec(&[
        "query",
        "--addr",
        &mem,
        "--token-file",
        &wrong,
        "--tls-ca",
        &ca,
        "stats",
    ]);
    assert!(!ok, "{out}");
}
