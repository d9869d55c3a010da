//! The `/api` router: every route with its own body limit and time limit
//! as layers (uploads get the upload limits, event streams run as long as
//! their run, the rest the request limits), the bearer-token check in front
//! of all of them, and JSON errors for routes and methods that do not exist.

use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::header;
use axum::middleware::{Next, from_fn_with_state};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};

use super::error::ApiError;
use super::handlers::{audit_jsonl, create_audit, delete_audit, events, list_audits, list_models, report_file, resume_audit, show_audit};
use super::state::ApiState;

/// The largest body a request other than an upload may carry (none takes one).
const SMALL_BODY_BYTES: usize = 16 << 10;

/// The `/api` routes, with auth, body limits and timeouts.
pub fn api_routes(state: Arc<ApiState>) -> Router {
    let limits = state.limits;
    let request = || from_fn_with_state(limits.request_timeout, time_limit);
    let upload = post(create_audit)
        .layer(DefaultBodyLimit::max(limits.max_upload_bytes))
        .layer(from_fn_with_state(limits.upload_timeout, time_limit));
    Router::new()
        .route("/api/models", get(list_models).layer(request()))
        .route("/api/audits", upload.merge(get(list_audits).layer(request())))
        .route("/api/audits/{id}", get(show_audit).delete(delete_audit).layer(request()))
        // A stream lasts as long as its run: no time limit.
        .route("/api/audits/{id}/events", get(events))
        .route("/api/audits/{id}/resume", post(resume_audit).layer(request()))
        .route("/api/audits/{id}/audit.jsonl", get(audit_jsonl).layer(request()))
        .route("/api/audits/{id}/files/{name}", get(report_file).layer(request()))
        .layer(DefaultBodyLimit::max(SMALL_BODY_BYTES))
        .fallback(|| async { ApiError::NotFound("no such API route; the routes are listed in DESIGN.md section 2".into()) })
        .method_not_allowed_fallback(|| async { ApiError::MethodNotAllowed })
        .layer(from_fn_with_state(Arc::clone(&state), authorize))
        .with_state(state)
}

/// Bearer-token check (only when the server has a token).
async fn authorize(State(state): State<Arc<ApiState>>, request: Request, next: Next) -> Response {
    if let Some(token) = &state.token {
        let sent = request.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok()).and_then(|v| v.strip_prefix("Bearer "));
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

/// Answers 408 (as the API's JSON error) when the route takes longer than `limit`.
async fn time_limit(State(limit): State<Duration>, request: Request, next: Next) -> Response {
    match tokio::time::timeout(limit, next.run(request)).await {
        Ok(response) => response,
        Err(_) => ApiError::Timeout(format!("the request took longer than {} s; nothing was stored", limit.as_secs())).into_response(),
    }
}
