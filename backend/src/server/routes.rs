//! The `/api` router: every route with its own body limit and time limit
//! as layers (uploads get the upload limits, event streams run as long as
//! their run, the rest the request limits), the bearer-token check in front
//! of all of them, and JSON errors for everything that fails: routes and
//! methods that do not exist, and the framework's own rejections (a path,
//! query or header that does not parse) turned into the API's shape.

use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::header;
use axum::middleware::{Next, from_fn_with_state};
use axum::response::{IntoResponse, Response};
use axum::routing::{any, get, post};

use super::error::ApiError;
use super::handlers::{audit_jsonl, create_audit, delete_audit, events, list_audits, list_models, report_file, resume_audit, show_audit};
use super::state::ApiState;

/// The largest body a request other than an upload may carry (none takes one).
const SMALL_BODY_BYTES: usize = 16 << 10;

/// The largest request head (request line and headers) the API reads.
///
/// hyper's own read-buffer limit (set to twice this in `listen`) bounds
/// memory but is soft: a head that arrives in one large read can pass it.
/// This check makes the answer the same every time: 431.
pub(super) const MAX_HEAD_BYTES: usize = 64 << 10;

/// The `/api` routes, with auth, body limits and timeouts.
pub fn api_routes(state: Arc<ApiState>) -> Router {
    let limits = state.limits;
    let request = || from_fn_with_state(TimeLimit { limit: limits.request_timeout, flag: "--request-timeout-s" }, time_limit);
    let upload = post(create_audit)
        .layer(DefaultBodyLimit::max(limits.max_upload_bytes))
        .layer(from_fn_with_state(TimeLimit { limit: limits.upload_timeout, flag: "--upload-timeout-s" }, time_limit));
    Router::new()
        .route("/api/models", get(list_models).layer(request()))
        .route("/api/audits", upload.merge(get(list_audits).layer(request())))
        .route("/api/audits/{id}", get(show_audit).delete(delete_audit).layer(request()))
        // A stream lasts as long as its run: no time limit.
        .route("/api/audits/{id}/events", get(events))
        .route("/api/audits/{id}/resume", post(resume_audit).layer(request()))
        .route("/api/audits/{id}/audit.jsonl", get(audit_jsonl).layer(request()))
        .route("/api/audits/{id}/files/{name}", get(report_file).layer(request()))
        // Every other path under /api, by any method: the API's 404, here
        // because the server's own fallback is the workbench's files.
        .route("/api/{*rest}", any(no_such_route))
        .route("/api/", any(no_such_route))
        .route("/api", any(no_such_route))
        .layer(DefaultBodyLimit::max(SMALL_BODY_BYTES))
        .fallback(no_such_route)
        .method_not_allowed_fallback(|| async { ApiError::MethodNotAllowed })
        .layer(from_fn_with_state(Arc::clone(&state), authorize))
        .layer(axum::middleware::from_fn(head_limit))
        .layer(axum::middleware::from_fn(json_errors))
        .with_state(state)
}

async fn no_such_route() -> ApiError {
    // DESIGN.md is the team's, beside the project: a client has the README.
    ApiError::NotFound("no such API route; the routes are listed in the README, section `cadet serve`".into())
}

/// Refuses a request whose head is larger than [`MAX_HEAD_BYTES`].
async fn head_limit(request: Request, next: Next) -> Response {
    // Each header line is `name: value\r\n`.
    let head_bytes = request.uri().to_string().len()
        + request.headers().iter().map(|(name, value)| name.as_str().len() + value.len() + 4).sum::<usize>();
    if head_bytes > MAX_HEAD_BYTES {
        let message = format!("the request's head is {head_bytes} bytes; the server reads at most {MAX_HEAD_BYTES}");
        return ApiError::Rejected { status: axum::http::StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE, message }.into_response();
    }
    next.run(request).await
}

/// Longest text of a rejection kept in its JSON message.
const REJECTION_TEXT_BYTES: usize = 2048;

/// Every error response of the API in DESIGN.md's shape: the API's own
/// errors already are; a rejection of axum's (plain text: a percent-encoding
/// that does not decode, a malformed query) is rewritten with its status,
/// a code for that status and its text.
async fn json_errors(request: Request, next: Next) -> Response {
    let response = next.run(request).await;
    let status = response.status();
    let is_json = response.headers().get(header::CONTENT_TYPE).is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return response;
    }
    let (mut parts, body) = response.into_parts();
    let text =
        axum::body::to_bytes(body, REJECTION_TEXT_BYTES).await.map(|b| String::from_utf8_lossy(&b).trim().to_string()).unwrap_or_default();
    let rewritten = ApiError::Rejected { status, message: rejection_message(status, &text) }.into_response();
    parts.headers.remove(header::CONTENT_LENGTH);
    parts.headers.extend(rewritten.headers().clone());
    Response::from_parts(parts, rewritten.into_body())
}

/// The words of a rejection: its text, or the status's reason when it has none.
fn rejection_message(status: axum::http::StatusCode, text: &str) -> String {
    let reason = status.canonical_reason().unwrap_or("error");
    if text.is_empty() { format!("the request was refused: {reason}") } else { format!("the request was refused ({reason}): {text}") }
}

/// Bearer-token check (only when the server has a token).
async fn authorize(State(state): State<Arc<ApiState>>, request: Request, next: Next) -> Response {
    if let Some(token) = &state.token {
        // The scheme's name is case-insensitive (RFC 9110, 11.1); the token is not.
        let sent = request
            .headers()
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.split_once(' '))
            .filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer"))
            .map(|(_, token)| token.trim_start());
        if !sent.is_some_and(|s| constant_time_eq(s.as_bytes(), token.as_bytes())) {
            return ApiError::Unauthorized.into_response();
        }
    }
    next.run(request).await
}

/// Compares without an early exit, so response time does not leak the token.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// A route's time limit and the flag of `cadet serve` that sets it.
#[derive(Debug, Clone, Copy)]
struct TimeLimit {
    limit: Duration,
    flag: &'static str,
}

/// Answers 408 (as the API's JSON error) when the route takes longer than its limit.
async fn time_limit(State(TimeLimit { limit, flag }): State<TimeLimit>, request: Request, next: Next) -> Response {
    match tokio::time::timeout(limit, next.run(request)).await {
        Ok(response) => response,
        Err(_) => {
            ApiError::Timeout(format!("the request took longer than {} s ({flag}); nothing was stored", limit.as_secs())).into_response()
        }
    }
}
