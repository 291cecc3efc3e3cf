//! A Prometheus text endpoint (`GET /metrics`, exposition format 0.0.4) on a port of its own,
//! for each process. Minimal HTTP/1.1 over a tokio listener: one response per connection.

use std::future::Future;
use std::net::SocketAddr;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// One metric line set: `# TYPE` plus the sample.
pub fn gauge(out: &mut String, name: &str, help: &str, value: f64) {
    out.push_str(&format!(
        "# HELP {name} {help}\n# TYPE {name} gauge\n{name} {value}\n"
    ));
}

/// The connection counters of this process's gRPC servers (`hec_proto::accept`).
pub fn connections(out: &mut String) {
    use hec_proto::accept::CONNECTIONS as C;
    use std::sync::atomic::Ordering::Relaxed;
    gauge(
        out,
        "hec_grpc_connections_open",
        "Client connections open now (accepted, not yet closed).",
        C.open.load(Relaxed) as f64,
    );
    counter(
        out,
        "hec_grpc_connections_accepted_total",
        "Client connections accepted.",
        C.accepted.load(Relaxed) as f64,
    );
    counter(
        out,
        "hec_grpc_connections_refused_total",
        "Connections closed at once because --max-connections were open.",
        C.refused.load(Relaxed) as f64,
    );
    counter(
        out,
        "hec_grpc_connections_silent_total",
        "Connections closed because the client sent nothing within --first-bytes-s.",
        C.silent.load(Relaxed) as f64,
    );
    counter(
        out,
        "hec_grpc_connections_idle_total",
        "Connections closed after --idle-s with no call open.",
        C.idle.load(Relaxed) as f64,
    );
    counter(
        out,
        "hec_grpc_connections_refused_per_address_total",
        "Connections closed at once because their client address held --max-connections-per-address.",
        C.refused_per_address.load(Relaxed) as f64,
    );
    counter(
        out,
        "hec_grpc_accept_failed_total",
        "Accepts that failed (out of file descriptors, a connection reset before accept).",
        C.accept_failed.load(Relaxed) as f64,
    );
    use hec_proto::receive::RECEIVE as R;
    gauge(
        out,
        "hec_grpc_receiving_bytes",
        "Bytes of request messages received and not yet handed on (bounded by --max-receiving-mib).",
        R.receiving_bytes.load(Relaxed) as f64,
    );
    counter(
        out,
        "hec_grpc_messages_too_large_total",
        "Request messages refused because their length was over their method's limit.",
        R.too_large.load(Relaxed) as f64,
    );
    counter(
        out,
        "hec_grpc_receive_over_budget_total",
        "Calls failed because --max-receiving-mib were being received at once.",
        R.over_budget.load(Relaxed) as f64,
    );
    counter(
        out,
        "hec_grpc_receive_evicted_total",
        "Stalled request messages failed to make room under --max-receiving-mib.",
        R.evicted.load(Relaxed) as f64,
    );
    counter(
        out,
        "hec_grpc_receive_timed_out_total",
        "Request messages not received in full within --message-receive-s.",
        R.timed_out.load(Relaxed) as f64,
    );
}

/// A counter (monotonic).
pub fn counter(out: &mut String, name: &str, help: &str, value: f64) {
    out.push_str(&format!(
        "# HELP {name} {help}\n# TYPE {name} counter\n{name} {value}\n"
    ));
}

/// One counter or gauge read from the metrics page on `addr` (None if unreachable or absent).
pub async fn scrape(addr: &str, name: &str) -> Option<f64> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await.ok()?;
    s.write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .ok()?;
    let mut out = String::new();
    tokio::time::timeout(
        std::time::Duration::from_secs(5),
        s.read_to_string(&mut out),
    )
    .await
    .ok()?
    .ok()?;
    value_of(&out, name)
}

/// The value of the sample `name` on a metrics page (None if absent).
pub fn value_of(page: &str, name: &str) -> Option<f64> {
    page.lines().find_map(|l| {
        l.strip_prefix(name)
            .filter(|r| r.starts_with(' '))
            .and_then(|v| v.trim().parse().ok())
    })
}

/// A response of [`serve_routes`]: content type and body.
pub type Page = (&'static str, String);

/// The content type of a metrics page.
pub const PROMETHEUS_TEXT: &str = "text/plain; version=0.0.4";

/// Serves `render()` as the metrics page on `addr` (`GET /metrics`, and `GET /`) until the
/// process ends.
pub async fn serve<F, Fut>(addr: SocketAddr, render: F) -> std::io::Result<()>
where
    F: Fn() -> Fut + Send + Sync + Clone + 'static,
    Fut: Future<Output = String> + Send,
{
    serve_routes(addr, move |path: String| {
        let render = render.clone();
        async move {
            match path.as_str() {
                "/metrics" | "/" => Some((PROMETHEUS_TEXT, render().await)),
                _ => None,
            }
        }
    })
    .await
}

/// Serves `route(path)` for every `GET` on `addr` until the process ends (None: 404). The
/// path comes without its query string. Minimal HTTP/1.1: one response per connection.
pub async fn serve_routes<F, Fut>(addr: SocketAddr, route: F) -> std::io::Result<()>
where
    F: Fn(String) -> Fut + Send + Sync + Clone + 'static,
    Fut: Future<Output = Option<Page>> + Send,
{
    let listener = tokio::net::TcpListener::bind(addr).await?;
    tracing::info!(addr = %listener.local_addr()?, "metrics on /metrics");
    tokio::spawn(async move {
        loop {
            let Ok((mut sock, _)) = listener.accept().await else {
                continue;
            };
            let route = route.clone();
            tokio::spawn(async move {
                let mut buf = [0u8; 2048];
                // The request line is all that matters; a client that sends nothing gets
                // its connection closed after the read times out.
                let n = match tokio::time::timeout(
                    std::time::Duration::from_secs(5),
                    sock.read(&mut buf),
                )
                .await
                {
                    Ok(Ok(n)) => n,
                    _ => return,
                };
                let req = String::from_utf8_lossy(&buf[..n]);
                let page = match request_path(&req) {
                    Some(path) => route(path.to_string()).await,
                    None => None,
                };
                let (status, (kind, body)) = match page {
                    Some(p) => ("200 OK", p),
                    None => (
                        "404 Not Found",
                        (
                            "text/plain",
                            "not found: GET /metrics is served here\n".to_string(),
                        ),
                    ),
                };
                let resp = format!(
                    "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n{body}",
                    body.len()
                );
                let _ = sock.write_all(resp.as_bytes()).await;
                let _ = sock.shutdown().await;
            });
        }
    });
    Ok(())
}

/// The path of a `GET` request line, without its query string (None: not a GET).
fn request_path(req: &str) -> Option<&str> {
    let target = req.strip_prefix("GET ")?.split(' ').next()?;
    Some(target.split('?').next().unwrap_or(target))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn request_paths_drop_the_query_and_refuse_other_methods() {
        assert_eq!(request_path("GET /metrics HTTP/1.1\r\n"), Some("/metrics"));
        assert_eq!(
            request_path("GET /api/status?t=3 HTTP/1.1\r\n"),
            Some("/api/status")
        );
        assert_eq!(request_path("GET / HTTP/1.1"), Some("/"));
        assert_eq!(request_path("POST / HTTP/1.1"), None);
        assert_eq!(request_path(""), None);
    }
}
