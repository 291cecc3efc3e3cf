//! Load and soak on loopback: a memory server process under 64 concurrent actor Push streams,
//! 90 s with no data directory and then 90 s with one (every acknowledgement durable), through
//! `hec bench load`. Nothing acknowledged is lost, the server stored exactly what was
//! acknowledged, its resident memory stops growing once the ring is full, and the durable run
//! took few snapshots for what it logged.

use std::process::Command;

#[test]
fn sixty_four_streams_with_and_without_a_data_directory_lose_nothing_and_stay_bounded() {
    let out = std::env::temp_dir().join(format!("hec-load-test-{}.json", std::process::id()));
    let status = Command::new(env!("CARGO_BIN_EXE_hec"))
        .args([
            "bench",
            "load",
            "--streams",
            "64",
            "--seconds",
            "90",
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
    // The same load with no data directory, in the same run, lost nothing either.
    let m = &r["memory_only"];
    assert_eq!(m["lost"], 0, "{r}");
    assert!(m["stream_errors"].as_array().unwrap().is_empty(), "{r}");
    assert!(n("durable_over_memory") > 0.0, "{r}");
    // A snapshot per LOG_CAP_SNAPSHOTS snapshots' worth of log at most (plus the time and
    // count rules: one a minute, one per 10^6 transitions), never one per MiB. Each logged
    // transition of this load is about 0.45 KB (s′ linked to the next s), a snapshot of the
    // full 100 000-transition table about 90 MB.
    let logged_mb = n("acked_transitions") * 0.45e-3;
    let by_size = logged_mb / (2.0 * 90.0);
    let by_count = n("acked_transitions") / 1e6;
    assert!(
        n("snapshots") <= by_size + by_count + 90.0 / 60.0 + 2.0,
        "{} snapshots for about {logged_mb:.0} MB logged: {r}",
        n("snapshots")
    );
    let _ = std::fs::remove_file(out);
}
