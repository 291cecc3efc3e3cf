//! Helpers shared by the end-to-end tests.

use std::sync::atomic::{AtomicU16, Ordering};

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
