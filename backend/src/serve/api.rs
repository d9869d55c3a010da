//! The audit API (DESIGN.md section 2, "Server API"): models, runs, their
//! event streams (SSE or NDJSON), history and deletion.

use std::convert::Infallible;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::body::{Body, Bytes};
use axum::extract::multipart::{Field, MultipartRejection};
use axum::extract::{DefaultBodyLimit, Multipart, Path, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Json, Response};
use axum::routing::{get, post};
use futures_util::StreamExt;
use serde::Deserialize;
use serde_json::{Value, json};
use tokio::sync::{mpsc, watch};

use super::error::ApiError;
use super::intake::{Intake, Received};
use super::models::{Catalog, Lookup, Model};
use super::runs::HeadStart;
use super::runs::{RunSpec, Runner, now_ms};
use super::store::{NewRun, Status, Store, StoredEvent, StoredFrame};
use crate::auditor::{AuditJob, FrameSource};
use crate::frames::FrameLimits;
use cadet_core::AuditParams;
use cadet_core::method::tcm::RemovalOperator;

/// What one request may carry.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Whole `POST /api/audits` body.
    pub max_upload_bytes: usize,
    /// One frame file.
    pub max_frame_bytes: u64,
    /// Frame files per run.
    pub max_frames: usize,
    /// Agents per frame (N).
    pub max_agents: usize,
    /// Every request but uploads and event streams.
    pub request_timeout: Duration,
    /// `POST /api/audits`, body included.
    pub upload_timeout: Duration,
}

impl Limits {
    pub(super) fn frame_limits(&self) -> FrameLimits {
        FrameLimits { max_agents: self.max_agents, max_file_bytes: self.max_frame_bytes }
    }
}

/// The API's shared state.
#[derive(Debug)]
pub struct ApiState {
    pub store: Arc<Store>,
    pub catalog: Arc<Catalog>,
    pub runner: Arc<Runner>,
    pub limits: Limits,
    /// Required as `Authorization: Bearer <token>` when set.
    pub token: Option<String>,
    /// Flips to true when the server stops: open streams end.
    pub shutdown: watch::Receiver<bool>,
}

type Api = State<Arc<ApiState>>;

/// The `/api` routes and `/healthz`, with auth and timeouts.
pub fn routes(state: Arc<ApiState>) -> Router {
    let api = Router::new()
        .route("/api/models", get(list_models))
        .route("/api/audits", post(create_audit).get(list_audits))
        .route("/api/audits/{id}", get(show_audit).delete(delete_audit))
        .route("/api/audits/{id}/events", get(events))
        .route("/api/audits/{id}/resume", post(resume_audit))
        .route("/api/audits/{id}/audit.jsonl", get(audit_jsonl))
        .route("/api/audits/{id}/files/{name}", get(report_file))
        .fallback(|| async { ApiError::not_found("no such API route; the routes are listed in DESIGN.md section 2") })
        .method_not_allowed_fallback(|| async {
            ApiError::new(StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed", "this route does not take that method")
        })
        .layer(DefaultBodyLimit::max(state.limits.max_upload_bytes))
        .layer(axum::middleware::from_fn_with_state(Arc::clone(&state), timeouts))
        .layer(axum::middleware::from_fn_with_state(Arc::clone(&state), authorize))
        .with_state(state);
    Router::new().route("/healthz", get(|| async { "ok" })).merge(api)
}

/// Bearer-token check (only when the server has a token).
async fn authorize(State(state): Api, request: Request, next: Next) -> Response {
    if let Some(token) = &state.token {
        let sent = request.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok()).and_then(|v| v.strip_prefix("Bearer "));
        if !sent.is_some_and(|s| constant_time_eq(s.as_bytes(), token.as_bytes())) {
            return ApiError::new(StatusCode::UNAUTHORIZED, "unauthorized", "send `Authorization: Bearer <token>` (the server's --token)")
                .into_response();
        }
    }
    next.run(request).await
}

/// Compares without an early exit, so response time does not leak the token.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Event streams run as long as their run; uploads get the upload timeout;
/// everything else the request timeout.
async fn timeouts(State(state): Api, request: Request, next: Next) -> Response {
    let path = request.uri().path();
    if path.ends_with("/events") {
        return next.run(request).await;
    }
    let limit =
        if request.method() == Method::POST && path == "/api/audits" { state.limits.upload_timeout } else { state.limits.request_timeout };
    match tokio::time::timeout(limit, next.run(request)).await {
        Ok(response) => response,
        Err(_) => ApiError::new(
            StatusCode::REQUEST_TIMEOUT,
            "timeout",
            format!("the request took longer than {} s; nothing was stored", limit.as_secs()),
        )
        .into_response(),
    }
}

async fn blocking<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f).await.map_err(ApiError::internal)
}

async fn list_models(State(state): Api) -> Result<Json<Vec<super::models::ModelInfo>>, ApiError> {
    let catalog = Arc::clone(&state.catalog);
    Ok(Json(blocking(move || catalog.scan()).await?))
}

/// Run ids are 16 lowercase hex digits; anything else is not a run.
fn check_id(id: &str) -> Result<(), ApiError> {
    if id.len() == 16 && id.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)) {
        Ok(())
    } else {
        Err(ApiError::not_found(format!("no audit run `{}`", truncate(id, 40))))
    }
}

fn truncate(s: &str, n: usize) -> String {
    s.chars().take(n).collect()
}

/// A fresh run id: 64 random bits (the std hasher's per-process random keys)
/// mixed with the time and a counter, as 16 hex digits.
fn new_run_id() -> String {
    use std::hash::{BuildHasher, Hasher};
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_i64(now_ms());
    h.write_u64(COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed));
    format!("{:016x}", h.finish())
}

/// `params` of `POST /api/audits`; every key optional, defaults as `cadet audit`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ParamsRequest {
    theta: Option<f64>,
    rho_lo: Option<f64>,
    rho_hi: Option<f64>,
    lambda: Option<f64>,
    removal: Option<String>,
    internal: Option<bool>,
}

/// Validated parameters and their canonical JSON (what the run shows).
pub(super) fn check_params(text: Option<&str>, limits: &Limits) -> Result<(AuditJob, Value), ApiError> {
    let request: ParamsRequest = match text.map(str::trim).filter(|t| !t.is_empty()) {
        Some(t) => serde_json::from_str(t).map_err(|e| {
            ApiError::bad_request(
                "invalid_params",
                format!("params: {e} (expected JSON like {{\"theta\": 0.5, \"rho_lo\": 0.2, \"rho_hi\": 0.6, \"lambda\": 1.0, \"removal\": \"mask\"}})"),
            )
        })?,
        None => ParamsRequest { theta: None, rho_lo: None, rho_hi: None, lambda: None, removal: None, internal: None },
    };
    let d = AuditParams::default();
    let params = AuditParams::new(
        request.theta.unwrap_or(d.theta()),
        request.rho_lo.unwrap_or(d.rho_lo()),
        request.rho_hi.unwrap_or(d.rho_hi()),
        request.lambda.unwrap_or(d.lambda()),
    )
    .map_err(|e| ApiError::bad_request("invalid_params", format!("params: {e}")))?;
    let (removal, removal_name) = match request.removal.as_deref().unwrap_or("mask") {
        "mask" | "null" => (RemovalOperator::Null, "mask"),
        "zero" => (RemovalOperator::Zero, "zero"),
        "mean" => (RemovalOperator::Mean, "mean"),
        "prototype" => {
            return Err(ApiError::bad_request(
                "invalid_params",
                "params: removal `prototype` needs a dictionary over every query of the set, which the streaming audit does not keep; use mask, zero or mean",
            ));
        }
        other => {
            return Err(ApiError::bad_request(
                "invalid_params",
                format!("params: removal `{}` is not one of mask, zero, mean", truncate(other, 40)),
            ));
        }
    };
    let internal = request.internal.unwrap_or(true);
    let job = AuditJob { params, removal, internal, limits: limits.frame_limits() };
    let canonical = json!({
        "theta": params.theta(), "rho_lo": params.rho_lo(), "rho_hi": params.rho_hi(), "lambda": params.lambda(),
        "removal": removal_name, "internal": internal,
    });
    Ok((job, canonical))
}

fn lookup(catalog: &Catalog, name: &str) -> Result<Arc<Model>, ApiError> {
    catalog.get(name).map_err(|why| match why {
        Lookup::Invalid => ApiError::bad_request(
            "invalid_model_name",
            format!("`{}` is not a model name (letters, digits, `.`, `_`, `-`; see GET /api/models)", truncate(name, 60)),
        ),
        Lookup::Unknown(_) if catalog.dir().is_none() => {
            ApiError::bad_request("unknown_model", "this server offers no models: start it with --models DIR")
        }
        Lookup::Unknown(names) => ApiError::bad_request(
            "unknown_model",
            format!("no model `{name}`; this server offers: {}", if names.is_empty() { "none".into() } else { names.join(", ") }),
        ),
        Lookup::Rejected(why) => {
            eprintln!("cadet serve: model `{name}` was requested but is not offered: {why}");
            ApiError::bad_request(
                "unknown_model",
                format!("model `{name}` does not fit the head contract and is not offered; the server log says why"),
            )
        }
    })
}

/// The client's file name without any directory part, printable, bounded.
fn display_name(field: &Field<'_>, index: usize) -> String {
    let raw = field.file_name().unwrap_or_default();
    let base = raw.rsplit(['/', '\\']).next().unwrap_or_default();
    let clean: String = base.chars().filter(|c| !c.is_control()).take(200).collect();
    if clean.is_empty() || clean == "." || clean == ".." { format!("frame_{index:04}.safetensors") } else { clean }
}

/// Reads a text field of at most `max` bytes.
async fn text_field(field: &mut Field<'_>, what: &str, max: usize) -> Result<String, ApiError> {
    let mut bytes = Vec::new();
    while let Some(chunk) = field.chunk().await.map_err(|e| multipart_error(&e))? {
        bytes.extend_from_slice(&chunk);
        if bytes.len() > max {
            return Err(ApiError::bad_request("invalid_field", format!("field `{what}` is over {max} bytes")));
        }
    }
    String::from_utf8(bytes).map_err(|_| ApiError::bad_request("invalid_field", format!("field `{what}` is not UTF-8 text")))
}

fn multipart_error(e: &axum::extract::multipart::MultipartError) -> ApiError {
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::too_large("the upload is over the server's body limit (--max-upload-mb); send fewer frames per run")
    } else {
        ApiError::bad_request("invalid_multipart", format!("the multipart body is malformed: {}", e.body_text()))
    }
}

/// `POST /api/audits`: multipart `model`, optional `params`, one `frames`
/// part per frame file → 202 `{id}`. Every frame is validated (file format,
/// limits, the model's contract) before the run exists; a rejected upload
/// leaves nothing stored. The checks, and the run's first stage when a job
/// is free, go on while the body arrives ([`Intake`]).
async fn create_audit(
    State(state): Api,
    headers: HeaderMap,
    multipart: Result<Multipart, MultipartRejection>,
) -> Result<Response, ApiError> {
    let limits = state.limits;
    if let Some(length) = headers.get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()).and_then(|v| v.parse::<u64>().ok())
        && length > limits.max_upload_bytes as u64
    {
        return Err(ApiError::too_large(format!(
            "the upload is {length} bytes, over the server's body limit of {} bytes (--max-upload-mb)",
            limits.max_upload_bytes
        )));
    }
    let Some(slot) = state.runner.try_reserve() else {
        let refusal = if state.runner.stopping() {
            ApiError::busy("the server is shutting down; retry when it is back", 30)
        } else {
            ApiError::busy("the audit queue is full; retry later", 10)
        };
        // A client that sent `Expect: 100-continue` is refused before it
        // sends the body. Others (browsers) are mid-upload: read and drop
        // the body first, or the connection closes under them and they see
        // a network error instead of the 503 and its Retry-After.
        let expects_continue = headers.get(header::EXPECT).is_some_and(|v| v.as_bytes().eq_ignore_ascii_case(b"100-continue"));
        if !expects_continue && let Ok(mut m) = multipart {
            while let Ok(Some(mut field)) = m.next_field().await {
                while let Ok(Some(_)) = field.chunk().await {}
            }
        }
        return Err(refusal);
    };
    let mut multipart = multipart.map_err(|e| {
        ApiError::new(
            e.status(),
            "invalid_multipart",
            format!("{}: send multipart/form-data with fields `model`, `params` and `frames`", e.body_text()),
        )
    })?;
    let id = new_run_id();
    let intake = Intake::start(Arc::clone(&state.store), Arc::clone(&state.runner), limits, id.clone());
    let mut received = match receive(&state, &mut multipart, &intake).await {
        Ok(()) => intake.finish().await?,
        Err(e) => return Err(intake.abandon(e).await),
    };
    let created_ms = now_ms();
    let model_name = received.model.info.name.clone();
    state.store.insert_run(&NewRun { id: &id, model: &model_name, params: &received.params, frames: &received.frames, created_ms })?;
    received.keep();
    let Received { model, frames, job, head_start, .. } = received;
    let count = frames.len();
    let sources = frames.iter().map(|f| frame_source(&state.store, &id, f)).collect();
    state.runner.start(slot, RunSpec { id: id.clone(), model, sources, job, head_start });
    let location = format!("/api/audits/{id}");
    let mut response =
        (StatusCode::ACCEPTED, Json(json!({ "id": id, "status": "queued", "frames": count, "events": format!("{location}/events") })))
            .into_response();
    if let Ok(v) = HeaderValue::from_str(&location) {
        response.headers_mut().insert(header::LOCATION, v);
    }
    Ok(response)
}

/// Where the auditor reads a stored frame.
pub(super) fn frame_source(store: &Store, id: &str, frame: &StoredFrame) -> FrameSource {
    let location = store.frame_location(id, frame);
    FrameSource { path: location.path, name: PathBuf::from(&frame.name), range: location.range }
}

/// Reads the body's parts and hands them to the intake in order. An error
/// here may stand for an earlier one the intake found ([`Intake::abandon`]).
async fn receive(state: &ApiState, multipart: &mut Multipart, intake: &Intake) -> Result<(), ApiError> {
    let limits = state.limits;
    let stopped = |_| ApiError::internal("the upload intake stopped without saying why");
    let mut count = 0;
    let mut last_frame_bytes = 0;
    while let Some(mut field) = multipart.next_field().await.map_err(|e| multipart_error(&e))? {
        match field.name().unwrap_or_default() {
            "model" => {
                let name = text_field(&mut field, "model", 256).await?.trim().to_string();
                let catalog = Arc::clone(&state.catalog);
                let model = blocking(move || lookup(&catalog, &name)).await??;
                intake.model(model).await.map_err(stopped)?;
            }
            "params" => intake.params(text_field(&mut field, "params", 4096).await?).await.map_err(stopped)?,
            "frames" => {
                let index = count;
                if index >= limits.max_frames {
                    return Err(ApiError::too_large(format!("more than {} frame files in one run (--max-frames)", limits.max_frames)));
                }
                count += 1;
                let name = display_name(&field, index);
                // The frames of a run are mostly one size: reserving the last
                // one's saves the copies of growing the buffer.
                let mut bytes = Vec::with_capacity(last_frame_bytes);
                while let Some(chunk) = field.chunk().await.map_err(|e| multipart_error(&e))? {
                    if (bytes.len() + chunk.len()) as u64 > limits.max_frame_bytes {
                        return Err(ApiError::too_large(format!(
                            "frame file `{name}` is over the {} byte frame limit (--max-frame-mb)",
                            limits.max_frame_bytes
                        )));
                    }
                    bytes.extend_from_slice(&chunk);
                }
                // A small frame after a large one gives the spare room back:
                // the read-ahead counts bytes received, not bytes reserved.
                if bytes.capacity() > 2 * bytes.len() {
                    bytes.shrink_to_fit();
                }
                last_frame_bytes = bytes.len();
                intake.frame(index, name, bytes).await.map_err(stopped)?;
            }
            other => {
                return Err(ApiError::bad_request(
                    "unknown_field",
                    format!("unknown field `{}`; the fields are `model`, `params` and `frames`", truncate(other, 40)),
                ));
            }
        }
    }
    Ok(())
}

async fn list_audits(State(state): Api) -> Result<Json<Value>, ApiError> {
    let store = Arc::clone(&state.store);
    let runs = blocking(move || store.runs()).await??;
    Ok(Json(serde_json::to_value(runs).map_err(ApiError::internal)?))
}

async fn show_audit(State(state): Api, Path(id): Path<String>) -> Result<Json<Value>, ApiError> {
    check_id(&id)?;
    let store = Arc::clone(&state.store);
    let (run, files, reports) = blocking(move || -> Result<_, ApiError> {
        let Some(run) = store.run(&id)? else { return Err(ApiError::not_found(format!("no audit run `{id}`"))) };
        let files = store.frames(&id)?;
        let reports = report_names(&store.report_dir(&id));
        Ok((run, files, reports))
    })
    .await??;
    let mut value = serde_json::to_value(run).map_err(ApiError::internal)?;
    value["files"] = serde_json::to_value(files).map_err(ApiError::internal)?;
    value["reports"] = json!(reports);
    Ok(Json(value))
}

/// The report files of a finished run (summary.md, figures), by name.
fn report_names(dir: &std::path::Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map(|entries| entries.flatten().filter_map(|e| e.file_name().to_str().map(str::to_string)).filter(|n| report_name_ok(n)).collect())
        .unwrap_or_default();
    names.sort();
    names
}

fn report_name_ok(name: &str) -> bool {
    super::models::valid_name(name) && (has_extension(name, "svg") || has_extension(name, "md"))
}

fn has_extension(name: &str, ext: &str) -> bool {
    std::path::Path::new(name).extension().is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

async fn report_file(State(state): Api, Path((id, name)): Path<(String, String)>) -> Result<Response, ApiError> {
    check_id(&id)?;
    if !report_name_ok(&name) {
        return Err(ApiError::not_found(format!("no report file `{}`", truncate(&name, 60))));
    }
    // The name is one of the directory's own entries, never a client path.
    let dir = state.store.report_dir(&id);
    let found = report_names(&dir).into_iter().find(|n| *n == name);
    let Some(name) = found else { return Err(ApiError::not_found(format!("no report file `{name}` for run `{id}`"))) };
    let bytes = tokio::fs::read(dir.join(&name)).await.map_err(ApiError::internal)?;
    let kind = if has_extension(&name, "svg") { "image/svg+xml" } else { "text/markdown; charset=utf-8" };
    Ok(([(header::CONTENT_TYPE, kind)], bytes).into_response())
}

async fn delete_audit(State(state): Api, Path(id): Path<String>) -> Result<StatusCode, ApiError> {
    check_id(&id)?;
    state.runner.cancel(&id);
    let store = Arc::clone(&state.store);
    let deleted = blocking(move || store.delete(&id)).await??;
    if deleted { Ok(StatusCode::NO_CONTENT) } else { Err(ApiError::not_found("no such audit run")) }
}

/// `POST /api/audits/{id}/resume`: re-queues an interrupted run. The audit
/// is recomputed from its stored uploads (it is deterministic); the events
/// already stored stay as they were, so streams continue where they left.
async fn resume_audit(State(state): Api, Path(id): Path<String>) -> Result<Response, ApiError> {
    check_id(&id)?;
    let store = Arc::clone(&state.store);
    let rid = id.clone();
    let (run, frames) = blocking(move || -> Result<_, ApiError> {
        let Some(run) = store.run(&rid)? else { return Err(ApiError::not_found(format!("no audit run `{rid}`"))) };
        Ok((run, store.frames(&rid)?))
    })
    .await??;
    if run.status != Status::Interrupted {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "not_interrupted",
            format!("run `{id}` is {}; only interrupted runs resume", run.status.name()),
        ));
    }
    let catalog = Arc::clone(&state.catalog);
    let model_name = run.model.clone();
    let model = blocking(move || lookup(&catalog, &model_name)).await??;
    let (job, _) = check_params(Some(&run.params.to_string()), &state.limits)?;
    let Some(slot) = state.runner.try_reserve() else { return Err(ApiError::busy("the audit queue is full; retry later", 10)) };
    if state.runner.live(&id).is_some() {
        return Err(ApiError::new(StatusCode::CONFLICT, "not_interrupted", format!("run `{id}` is already queued")));
    }
    state.store.set_status(&id, Status::Queued, now_ms())?;
    let sources = frames.iter().map(|f| frame_source(&state.store, &id, f)).collect();
    state.runner.start(slot, RunSpec { id: id.clone(), model, sources, job, head_start: HeadStart::default() });
    Ok((StatusCode::ACCEPTED, Json(json!({ "id": id, "status": "queued" }))).into_response())
}

/// `GET /api/audits/{id}/audit.jsonl`: the run's frame records, one per
/// line, exactly as `cadet audit` writes them.
async fn audit_jsonl(State(state): Api, Path(id): Path<String>) -> Result<Response, ApiError> {
    check_id(&id)?;
    let store = Arc::clone(&state.store);
    let text = blocking(move || -> Result<String, ApiError> {
        if store.status(&id)?.is_none() {
            return Err(ApiError::not_found(format!("no audit run `{id}`")));
        }
        let mut out = String::new();
        let mut after = 0;
        loop {
            let batch = store.events_after(&id, after, 1024)?;
            let Some(last) = batch.last() else { break };
            after = last.seq;
            for e in batch.iter().filter(|e| e.kind == "frame") {
                out.push_str(&e.data);
                out.push('\n');
            }
        }
        Ok(out)
    })
    .await??;
    Ok(([(header::CONTENT_TYPE, "application/x-ndjson")], text).into_response())
}

#[derive(Debug, Deserialize)]
struct EventsQuery {
    /// Resume after this event id (as `Last-Event-ID`; for NDJSON clients).
    after: Option<u64>,
}

/// What a stream sends: a stored event, or a notice that is not part of
/// the run's stored stream (so it has no id and does not move resumption).
enum Item {
    Stored(StoredEvent),
    Notice(&'static str, Value),
}

/// `GET /api/audits/{id}/events`: the run's stream from the start (or
/// after `Last-Event-ID` / `?after=`), live until the run ends.
async fn events(
    State(state): Api,
    Path(id): Path<String>,
    Query(query): Query<EventsQuery>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    check_id(&id)?;
    let after = match headers.get("last-event-id") {
        Some(v) => v
            .to_str()
            .ok()
            .and_then(|s| s.trim().parse::<u64>().ok())
            .ok_or_else(|| ApiError::bad_request("invalid_last_event_id", "Last-Event-ID must be an event id (a whole number)"))?,
        None => query.after.unwrap_or(0),
    };
    if state.store.status(&id)?.is_none() {
        return Err(ApiError::not_found(format!("no audit run `{id}`")));
    }
    let ndjson = headers.get(header::ACCEPT).and_then(|v| v.to_str().ok()).is_some_and(|a| a.contains("application/x-ndjson"));
    let (tx, rx) = mpsc::channel::<Item>(64);
    tokio::spawn(forward(Arc::clone(&state), id, after, tx));
    let items = futures_util::stream::unfold(rx, |mut rx| async move { rx.recv().await.map(|item| (item, rx)) });
    if ndjson {
        let lines = items.map(|item| {
            let line = match item {
                Item::Stored(e) => format!("{{\"type\":\"{}\",\"id\":{},\"data\":{}}}\n", e.kind, e.seq, e.data),
                Item::Notice(kind, data) => format!("{}\n", json!({ "type": kind, "data": data })),
            };
            Ok::<_, Infallible>(Bytes::from(line))
        });
        let mut response = Body::from_stream(lines).into_response();
        let h = response.headers_mut();
        h.insert(header::CONTENT_TYPE, HeaderValue::from_static("application/x-ndjson"));
        h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
        return Ok(response);
    }
    let sse = items.map(|item| {
        Ok::<_, Infallible>(match item {
            Item::Stored(e) => Event::default().event(e.kind).id(e.seq.to_string()).data(e.data),
            Item::Notice(kind, data) => Event::default().event(kind).data(data.to_string()),
        })
    });
    Ok(Sse::new(sse).keep_alive(KeepAlive::new().interval(Duration::from_secs(15))).into_response())
}

/// Sends the stored events after `after`, then each new one as the run
/// commits it, until the run is final, the client leaves or the server stops.
async fn forward(state: Arc<ApiState>, id: String, mut after: u64, tx: mpsc::Sender<Item>) {
    let mut shutdown = state.shutdown.clone();
    // Subscribe before reading, so no event committed in between is missed.
    let mut live = state.runner.live(&id).map(|l| l.events.subscribe());
    loop {
        let batch = match state.store.events_after(&id, after, 256) {
            Ok(b) => b,
            Err(e) => {
                let _ = tx
                    .send(Item::Notice("error", json!({ "code": "internal", "message": ApiError::internal(e).message, "fatal": true })))
                    .await;
                return;
            }
        };
        if !batch.is_empty() {
            for e in batch {
                after = e.seq;
                if tx.send(Item::Stored(e)).await.is_err() {
                    return;
                }
            }
            continue;
        }
        match state.store.status(&id) {
            Ok(None) => {
                let _ = tx.send(Item::Notice("error", json!({ "code": "deleted", "message": "the run was deleted", "fatal": true }))).await;
                return;
            }
            Ok(Some(Status::Interrupted)) => {
                let message = format!("the server stopped during this run; POST /api/audits/{id}/resume continues it");
                let _ = tx.send(Item::Notice("error", json!({ "code": "interrupted", "message": message, "fatal": true }))).await;
                return;
            }
            Ok(Some(s)) if s.is_final() => return,
            Ok(Some(_)) => {}
            Err(e) => {
                eprintln!("cadet serve: stream of {id}: {e}");
                return;
            }
        }
        if live.is_none() {
            live = state.runner.live(&id).map(|l| l.events.subscribe());
        }
        let ended = if let Some(rx) = live.as_mut() {
            tokio::select! {
                r = rx.changed() => r.is_err(),
                _ = shutdown.changed() => return,
                () = tx.closed() => return,
            }
        } else {
            // Queued in the database but not handed to the runner yet.
            tokio::select! {
                () = tokio::time::sleep(Duration::from_millis(20)) => false,
                _ = shutdown.changed() => return,
                () = tx.closed() => return,
            }
        };
        if ended {
            live = None;
        }
    }
}
