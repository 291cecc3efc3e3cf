//! Hostile and careless clients, as an outside client would write them from `hec.proto` and
//! the HTTP/2 and gRPC specifications: raw HTTP/2 calls that declare large messages and stall,
//! sockets that never speak, connections that go idle. `hec bench abuse` and the abuse tests
//! run them against real server processes.

use anyhow::{anyhow, Context, Result};
use bytes::Bytes;
use std::time::Duration;
use tokio::net::TcpStream;

/// An HTTP/2 connection that sends gRPC frames by hand.
pub struct RawClient {
    send: h2::client::SendRequest<Bytes>,
    conn: tokio::task::JoinHandle<()>,
}

/// One call opened by [`RawClient::call`].
pub struct RawCall {
    /// The server's answer.
    pub response: h2::client::ResponseFuture,
    /// The request body.
    pub body: h2::SendStream<Bytes>,
}

impl RawClient {
    /// Connects to `addr` (`host:port`) and completes the HTTP/2 handshake.
    pub async fn connect(addr: &str) -> Result<Self> {
        let tcp = TcpStream::connect(addr)
            .await
            .with_context(|| format!("connecting to {addr}"))?;
        tcp.set_nodelay(true)?;
        let (send, conn) = h2::client::Builder::new()
            .initial_window_size(4 << 20)
            .initial_connection_window_size(16 << 20)
            .handshake::<_, Bytes>(tcp)
            .await
            .context("HTTP/2 handshake")?;
        let conn = tokio::spawn(async move {
            let _ = conn.await;
        });
        Ok(Self { send, conn })
    }

    /// Whether the server has closed the connection.
    pub fn closed(&self) -> bool {
        self.conn.is_finished()
    }

    /// Opens a gRPC call of `path` (`/hec.v1.Memory/Insert`), with `token` as its bearer.
    pub async fn call(&mut self, path: &str, token: Option<&str>) -> Result<RawCall> {
        let mut send = self
            .send
            .clone()
            .ready()
            .await
            .context("opening a stream")?;
        let mut req = http::Request::post(format!("http://localhost{path}"))
            .header("content-type", "application/grpc")
            .header("te", "trailers");
        if let Some(t) = token {
            req = req.header("authorization", format!("Bearer {t}"));
        }
        let (response, body) = send
            .send_request(req.body(())?, false)
            .context("sending the request headers")?;
        self.send = send;
        Ok(RawCall { response, body })
    }
}

impl Drop for RawClient {
    fn drop(&mut self) {
        self.conn.abort();
    }
}

/// Sends `data` on `body`, waiting for flow-control credit (so what returns has reached the
/// server's window, not a client buffer).
pub async fn send_all(body: &mut h2::SendStream<Bytes>, mut data: Bytes, end: bool) -> Result<()> {
    while !data.is_empty() {
        body.reserve_capacity(data.len().min(1 << 20));
        let granted = std::future::poll_fn(|cx| body.poll_capacity(cx))
            .await
            .ok_or_else(|| anyhow!("the stream was closed"))??;
        if granted == 0 {
            continue;
        }
        let piece = data.split_to(granted.min(data.len()));
        body.send_data(piece, false)?;
    }
    if end {
        body.send_data(Bytes::new(), true)?;
    }
    Ok(())
}

/// A gRPC frame header: uncompressed, `len` bytes to follow.
pub fn frame_header(len: u32) -> Bytes {
    let mut h = vec![0u8];
    h.extend_from_slice(&len.to_be_bytes());
    Bytes::from(h)
}

/// Declares a message of `declared` bytes on `body` and sends `sent` bytes of it (zeros).
pub async fn half_message(
    body: &mut h2::SendStream<Bytes>,
    declared: u32,
    sent: usize,
) -> Result<()> {
    send_all(body, frame_header(declared), false).await?;
    let block = Bytes::from(vec![0u8; 1 << 20]);
    let mut left = sent;
    while left > 0 {
        let n = left.min(block.len());
        send_all(body, block.slice(..n), false).await?;
        left -= n;
    }
    Ok(())
}

/// What a call got back.
#[derive(Debug)]
pub struct Answer {
    /// The gRPC status code.
    pub code: i32,
    /// The status message, decoded.
    pub message: String,
    /// The response body: the gRPC frames of the reply messages.
    pub data: Vec<u8>,
}

/// The gRPC status code and message of a call's answer (from the headers of a
/// trailers-only answer, else from the trailers), within `within`.
pub async fn status_of(
    response: h2::client::ResponseFuture,
    within: Duration,
) -> Result<(i32, String)> {
    answer(response, within).await.map(|a| (a.code, a.message))
}

/// A call's whole answer, within `within`.
pub async fn answer(response: h2::client::ResponseFuture, within: Duration) -> Result<Answer> {
    tokio::time::timeout(within, async {
        let r = response.await.context("the call's response")?;
        let pick = |h: &http::HeaderMap| {
            h.get("grpc-status").map(|s| {
                let code = s.to_str().ok().and_then(|s| s.parse().ok()).unwrap_or(-1);
                let msg = percent_decode(
                    h.get("grpc-message")
                        .and_then(|m| m.to_str().ok())
                        .unwrap_or(""),
                );
                (code, msg)
            })
        };
        if let Some((code, message)) = pick(r.headers()) {
            return Ok(Answer {
                code,
                message,
                data: Vec::new(),
            });
        }
        let mut body = r.into_body();
        let mut data = Vec::new();
        while let Some(d) = body.data().await {
            let d = d?;
            let _ = body.flow_control().release_capacity(d.len());
            data.extend_from_slice(&d);
        }
        let trailers = body.trailers().await?.unwrap_or_default();
        let (code, message) =
            pick(&trailers).ok_or_else(|| anyhow!("no grpc-status in the answer"))?;
        Ok(Answer {
            code,
            message,
            data,
        })
    })
    .await
    .map_err(|_| anyhow!("no answer within {within:?}"))?
}

/// A `grpc-message` as sent (percent-encoded, as the gRPC HTTP/2 mapping says) made readable.
fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = |c: u8| (c as char).to_digit(16);
        if b[i] == b'%' && i + 2 < b.len() {
            if let (Some(h), Some(l)) = (hex(b[i + 1]), hex(b[i + 2])) {
                out.push((h * 16 + l) as u8);
                i += 3;
                continue;
            }
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}
