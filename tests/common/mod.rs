//! Helpers shared by the end-to-end tests.

#![allow(dead_code)]

use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU16, Ordering};

/// A child process killed (SIGKILL) and reaped when dropped, whatever the test did.
pub(crate) struct Proc(pub(crate) Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Proc {
    /// Sends `signal` (`-9`, `-STOP`, `-CONT`, …) with kill(1).
    pub(crate) fn signal(&self, signal: &str) {
        let ok = Command::new("kill")
            .args([signal, &self.0.id().to_string()])
            .status()
            .expect("kill runs")
            .success();
        assert!(ok, "kill {signal} {}", self.0.id());
    }

    /// Resident memory of the process in MiB (VmRSS), and its peak (VmHWM).
    pub(crate) fn rss_mib(&self) -> (f64, f64) {
        let status = format!("/proc/{}/status", self.0.id());
        assert!(
            std::path::Path::new(&status).exists(),
            "the process is alive"
        );
        hec::bench::load::rss_mib(self.0.id())
    }
}

/// Starts `hec` with `args`, its output discarded (warnings and errors to `log` if given).
pub(crate) fn spawn_logged(args: &[&str], log: Option<&std::path::Path>) -> Proc {
    let stderr = match log {
        Some(p) => Stdio::from(std::fs::File::create(p).expect("log file")),
        None => Stdio::null(),
    };
    Proc(
        Command::new(env!("CARGO_BIN_EXE_hec"))
            .args(args)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .expect("hec starts"),
    )
}

/// Starts `hec` with `args`, its output discarded.
pub(crate) fn spawn(args: &[&str]) -> Proc {
    spawn_logged(args, None)
}

/// A loopback port that is free now, taken below Linux's ephemeral range (32768–60999) so
/// that no outgoing connection of the processes under test can grab it before they bind it.
pub(crate) fn free_port() -> u16 {
    static NEXT: AtomicU16 = AtomicU16::new(0);
    let base = 20_000 + (std::process::id() % 500) as u16 * 20;
    loop {
        let p = base + NEXT.fetch_add(1, Ordering::Relaxed) % 2_000;
        if std::net::TcpListener::bind(("127.0.0.1", p)).is_ok() {
            return p;
        }
    }
}

/// A fresh, empty directory `hec-{suite}-{name}-{pid}` under the system's temp directory.
pub(crate) fn tempdir(suite: &str, name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("hec-{suite}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Observation size and K of the memory server's default (OptionEM on Four Rooms).
pub(crate) fn memory_shape() -> (usize, usize) {
    let cfg = hec_core::config::Config::load_for(
        Some(hec_core::config::AlgoName::Optionem),
        Some("four-rooms"),
        None,
    )
    .unwrap();
    let spec = hec_core::env::make(&cfg.env, 0).unwrap().spec();
    (spec.obs_dim, cfg.num_options())
}

/// A TOML that lets actors insert without a learner (the sample-to-insert limiter wide open),
/// Four Rooms with a memory of `capacity`, written to `dir/hec.toml`.
pub(crate) fn open_config(dir: &std::path::Path, capacity: usize) -> std::path::PathBuf {
    let p = dir.join("hec.toml");
    std::fs::write(
        &p,
        format!(
            "[env]\nname = \"four-rooms\"\n[train]\nmemory_capacity = {capacity}\nratio_slack = 1000000000\nupdates_per_step = 1000000.0\nlearning_starts = 1\n"
        ),
    )
    .unwrap();
    p
}

/// A memory client of the server at `addr` once it answers Stats, waiting until `deadline`.
pub(crate) async fn connect(
    addr: &str,
    deadline: std::time::Instant,
) -> hec_proto::v1::memory_client::MemoryClient<hec_proto::security::AuthChannel> {
    loop {
        if let Ok(ch) = hec_proto::connect(addr.to_string()).await {
            let mut c = hec_proto::v1::memory_client::MemoryClient::new(ch)
                .max_decoding_message_size(hec_proto::MAX_MESSAGE_BYTES);
            if c.stats(hec_proto::v1::StatsRequest {}).await.is_ok() {
                return c;
            }
        }
        assert!(
            std::time::Instant::now() < deadline,
            "{addr} did not come up"
        );
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
}

/// How `p` exited, waiting for it until `deadline` (then failing with `still_running`).
pub(crate) async fn exit_status(
    p: &mut Proc,
    deadline: std::time::Instant,
    still_running: &str,
) -> std::process::ExitStatus {
    loop {
        if let Some(s) = p.0.try_wait().unwrap() {
            return s;
        }
        assert!(std::time::Instant::now() < deadline, "{still_running}");
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
}
