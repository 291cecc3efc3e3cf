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
        hec::bench_load::rss_mib(self.0.id())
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
