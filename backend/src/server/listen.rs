//! The accept loop of `cadet serve` (in place of `axum::serve`, which takes
//! no settings): HTTP/1.1 connections with a deadline for the request head,
//! so a client that opens connections and never finishes its headers holds
//! none of them for long; TCP_NODELAY (events are small writes); hyper's
//! own answers to heads it cannot parse in the API's JSON error shape; and
//! a graceful shutdown that stops accepting and waits for the open
//! connections to finish.

use std::future::Future;
use std::io;
use std::pin::{Pin, pin};
use std::task::{Context, Poll, ready};
use std::time::Duration;

use axum::Router;
use cadet_api::{ErrorBody, ErrorCode, ErrorDetail};
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpListener;

/// Serves `router` on `listener` until `shutdown` resolves, then drains.
pub(super) async fn serve(listener: TcpListener, router: Router, header_timeout: Duration, shutdown: impl Future<Output = ()>) {
    let graceful = GracefulShutdown::new();
    let mut shutdown = pin!(shutdown);
    loop {
        let stream = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => stream,
                Err(e) => {
                    // Out of file descriptors and the like: back off rather than spin.
                    eprintln!("cadet serve: accepting a connection: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            () = &mut shutdown => break,
        };
        let _ = stream.set_nodelay(true);
        let connection = hyper::server::conn::http1::Builder::new()
            .timer(TokioTimer::new())
            .header_read_timeout(header_timeout)
            .max_buf_size(2 * super::routes::MAX_HEAD_BYTES)
            .serve_connection(TokioIo::new(JsonParseErrors::new(stream)), TowerToHyperService::new(router.clone()));
        let connection = graceful.watch(connection);
        tokio::spawn(async move {
            // A client that leaves mid-request is not the server's error.
            let _ = connection.await;
        });
    }
    drop(listener);
    graceful.shutdown().await;
}

// ---------------------------------------------------------------- hyper's own answers

/// A connection whose bodiless error answers are rewritten as the API's JSON.
///
/// hyper answers a request head it cannot parse by itself, before any route
/// runs: a status line (400 for a malformed request line or header such as
/// `Content-Length: -5`, 414 for an over-long URI, 431 for over-large
/// headers), `content-length: 0`, and no body. Every answer the router
/// gives has a body (errors are JSON), so a head of that shape can only be
/// hyper's; this wrapper replaces it on the way out, so every error a
/// client gets from `cadet serve` has the one shape of DESIGN.md section 2.
#[derive(Debug)]
pub(super) struct JsonParseErrors<S> {
    inner: S,
    /// A rewritten answer still to be sent, and how much of it is.
    pending: Vec<u8>,
    sent: usize,
}

impl<S> JsonParseErrors<S> {
    pub(super) fn new(inner: S) -> Self {
        Self { inner, pending: Vec::new(), sent: 0 }
    }
}

impl<S: AsyncWrite + Unpin> JsonParseErrors<S> {
    fn poll_pending(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        while self.sent < self.pending.len() {
            let n = ready!(Pin::new(&mut self.inner).poll_write(cx, &self.pending[self.sent..]))?;
            if n == 0 {
                return Poll::Ready(Err(io::ErrorKind::WriteZero.into()));
            }
            self.sent += n;
        }
        self.pending.clear();
        self.sent = 0;
        Poll::Ready(Ok(()))
    }
}

impl<S: AsyncRead + Unpin> AsyncRead for JsonParseErrors<S> {
    fn poll_read(self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_read(cx, buf)
    }
}

impl<S: AsyncWrite + Unpin> AsyncWrite for JsonParseErrors<S> {
    fn poll_write(self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<io::Result<usize>> {
        let this = self.get_mut();
        ready!(this.poll_pending(cx))?;
        if let Some(rewritten) = rewrite_parse_error(buf) {
            this.pending = rewritten;
            // The caller's bytes are taken; the rewrite goes out in their
            // place, here or on the flush that follows.
            if let Poll::Ready(Err(e)) = this.poll_pending(cx) {
                return Poll::Ready(Err(e));
            }
            return Poll::Ready(Ok(buf.len()));
        }
        Pin::new(&mut this.inner).poll_write(cx, buf)
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        ready!(this.poll_pending(cx))?;
        Pin::new(&mut this.inner).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        ready!(this.poll_pending(cx))?;
        Pin::new(&mut this.inner).poll_shutdown(cx)
    }

    // One write per answer head: hyper then writes a head as one buffer.
    fn is_write_vectored(&self) -> bool {
        false
    }
}

/// The JSON answer that replaces `written` when it is one of hyper's
/// bodiless parse-error answers, else `None`.
fn rewrite_parse_error(written: &[u8]) -> Option<Vec<u8>> {
    let head = std::str::from_utf8(written).ok()?;
    let head = head.strip_suffix("\r\n\r\n").filter(|h| h.starts_with("HTTP/1.1 ") && !h.contains("\r\n\r\n"))?;
    let mut lines = head.split("\r\n");
    let status_line = lines.next()?;
    let status: u16 = status_line.split(' ').nth(1)?.parse().ok()?;
    let (code, message) = match status {
        400 => (
            ErrorCode::BadRequest,
            "the request's head does not parse (a malformed request line or header, such as a Content-Length that is not a number)",
        ),
        414 => (ErrorCode::UriTooLong, "the request's URI is longer than the server reads"),
        431 => (ErrorCode::HeadersTooLarge, "the request's headers are larger than the server reads"),
        _ => return None,
    };
    let headers: Vec<&str> = lines.collect();
    let bodiless = headers.iter().any(|h| h.eq_ignore_ascii_case("content-length: 0"));
    if !bodiless || headers.iter().any(|h| h.to_ascii_lowercase().starts_with("content-type:")) {
        return None;
    }
    let body = serde_json::to_string(&ErrorBody { error: ErrorDetail { code, message: message.to_string() } }).ok()?;
    let mut out = format!("{status_line}\r\n");
    for h in headers.iter().filter(|h| !h.to_ascii_lowercase().starts_with("content-length:")) {
        out.push_str(h);
        out.push_str("\r\n");
    }
    out.push_str("content-type: application/json\r\ncontent-length: ");
    out.push_str(&body.len().to_string());
    out.push_str("\r\n\r\n");
    out.push_str(&body);
    Some(out.into_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hypers_bodiless_parse_errors_become_json_and_nothing_else_changes() {
        let head = b"HTTP/1.1 414 URI Too Long\r\ncontent-length: 0\r\ndate: Thu, 17 Dec 2026 10:00:00 GMT\r\n\r\n";
        let out = String::from_utf8(rewrite_parse_error(head).unwrap()).unwrap();
        let (head, body) = out.split_once("\r\n\r\n").unwrap();
        assert!(head.starts_with("HTTP/1.1 414 URI Too Long\r\ndate: Thu, 17 Dec 2026 10:00:00 GMT\r\ncontent-type: application/json\r\n"));
        assert!(head.ends_with(&format!("content-length: {}", body.len())));
        let parsed: ErrorBody = serde_json::from_str(body).unwrap();
        assert_eq!(parsed.error.code, ErrorCode::UriTooLong);
        // A router answer, an answer with a body, a success: untouched.
        assert_eq!(rewrite_parse_error(b"HTTP/1.1 400 Bad Request\r\ncontent-type: application/json\r\ncontent-length: 0\r\n\r\n"), None);
        assert_eq!(rewrite_parse_error(b"HTTP/1.1 400 Bad Request\r\ncontent-length: 12\r\n\r\n"), None);
        assert_eq!(rewrite_parse_error(b"HTTP/1.1 200 OK\r\ncontent-length: 0\r\n\r\n"), None);
        assert_eq!(rewrite_parse_error(b"HTTP/1.1 400 Bad Request\r\ncontent-length: 0\r\n\r\n{}"), None);
        assert_eq!(rewrite_parse_error(b"{\"type\":\"frame\"}"), None);
    }
}
