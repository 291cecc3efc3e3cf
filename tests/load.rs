//! Load and soak on loopback: a memory server process with its data directory (every
//! acknowledgement durable) under 64 concurrent actor Push streams for three minutes, through
//! `hec bench load`. Nothing acknowledged is lost, the server stored exactly what was
//! acknowledged, and its resident memory stops growing once the ring is full.

use std::process::Command;

#[test]
fn sixty_four_streams_for_three_minutes_lose_nothing_and_stay_bounded() {
    let out = std::env::temp_dir().join(format!("hec-load-test-{}.json", std::process::id()));
    let status = Command::new(env!("CARGO_BIN_EXE_hec"))
        .args([
            "bench",
            "load",
            "--streams",
            "64",
            "--seconds",
            "180",
            "--capacity",
            "100000",
        ])
        .arg("--out")
        .arg(&out)
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::null())
        .status()
        .expect("hec runs");
    assert!(status.success());
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let n = |k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k} in {r}"));
    assert_eq!(r["streams"], 64);
    assert!(r["stream_errors"].as_array().unwrap().is_empty(), "{r}");
    assert_eq!(n("lost"), 0.0, "{r}");
    assert!(n("acked") > 1000.0, "{r}");
    assert_eq!(
        n("server_inserted"),
        n("acked_transitions"),
        "stored exactly what was acknowledged: {r}"
    );
    assert_eq!(n("server_size"), 100_000.0, "the ring filled: {r}");
    // Bounded by the capacity: no growth after the first third beyond allocator noise (sampled
    // every half second, so a table-sized allocation per snapshot, one every few seconds here,
    // would show), and a peak of the table, the one snapshot image of it and the streams'
    // buffers.
    assert!(n("rss_mb_at_end") <= n("rss_mb_at_one_third") + 64.0, "{r}");
    assert!(
        n("rss_mb_max_after_one_third") <= n("rss_mb_at_one_third") + 64.0,
        "{r}"
    );
    assert!(n("peak_rss_mb") < 1024.0, "{r}");
    assert!(n("p99_ms") >= n("p50_ms"));
    let _ = std::fs::remove_file(out);
}
