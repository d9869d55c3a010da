//! The audit API (DESIGN.md section 2, "Server API"): models, runs, their
//! event streams (SSE or NDJSON), history and deletion.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::body::{Body, Bytes};
use axum::extract::multipart::MultipartRejection;
use axum::extract::{Multipart, Path, RawQuery, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Json, Response};
use cadet_api::{Accepted, ErrorCode, EventKind, ModelInfo, RunDetail, RunInfo, RunStatus, StreamError, ndjson_line};
use futures_util::StreamExt;
use tokio::sync::mpsc;

use super::blocking;
use super::error::{ApiError, clip};
use super::intake::{Intake, Received};
use super::runs::{EarlyStart, RunSpec, now_ms};
use super::state::ApiState;
use super::store::{NewRun, Store, StoreError, StoredEvent};
use super::upload::receive;
use crate::runner::AuditJob;

type Api = State<Arc<ApiState>>;

pub(super) async fn list_models(State(state): Api) -> Result<Json<Vec<ModelInfo>>, ApiError> {
    let catalog = Arc::clone(&state.catalog);
    Ok(Json(blocking(move || catalog.scan()).await?))
}

/// Run ids are 16 lowercase hex digits; anything else is not a run.
fn check_id(id: &str) -> Result<(), ApiError> {
    if id.len() == 16 && id.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)) {
        Ok(())
    } else {
        Err(ApiError::NotFound(format!("no audit run `{}`", clip(id, 40))))
    }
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

/// `POST /api/audits`: multipart `model`, optional `params`, one `frames`
/// part per frame file → 202 `{id}`. Every frame is validated (file format,
/// limits, the model's contract) before the run exists; a rejected upload
/// leaves nothing stored. The checks, and the run's first stage when a job
/// is free, go on while the body arrives ([`Intake`]).
pub(super) async fn create_audit(
    State(state): Api,
    headers: HeaderMap,
    multipart: Result<Multipart, MultipartRejection>,
) -> Result<Response, ApiError> {
    let limits = state.limits;
    if let Some(length) = headers.get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()).and_then(|v| v.parse::<u64>().ok())
        && length > limits.max_upload_bytes as u64
    {
        return Err(ApiError::PayloadTooLarge(format!(
            "the upload is {length} bytes, over the server's body limit of {} bytes (--max-upload-mb)",
            limits.max_upload_bytes
        )));
    }
    let Some(place) = state.runner.try_reserve() else {
        let refusal = if state.runner.stopping() {
            ApiError::Busy { message: "the server is shutting down; retry when it is back".into(), retry_after_s: 30 }
        } else {
            queue_full()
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
    let content_type = headers.get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).unwrap_or("");
    if !content_type.to_ascii_lowercase().starts_with("multipart/form-data") {
        let sent =
            if content_type.is_empty() { String::from("no Content-Type") } else { format!("Content-Type `{}`", clip(content_type, 60)) };
        return Err(ApiError::InvalidMultipart {
            status: StatusCode::UNSUPPORTED_MEDIA_TYPE,
            message: format!("the upload has {sent}: send multipart/form-data with fields `model`, `params` and `frames`"),
        });
    }
    let mut multipart = multipart.map_err(|e| ApiError::InvalidMultipart {
        status: e.status(),
        message: format!("{}: send multipart/form-data with fields `model`, `params` and `frames`", e.body_text()),
    })?;
    let id = new_run_id();
    let intake = Intake::start(Arc::clone(&state.store), Arc::clone(&state.runner), limits, id.clone());
    let mut received = match receive(&state, &mut multipart, &intake).await {
        Ok(()) => intake.finish().await?,
        Err(e) => {
            let refusal = intake.abandon(e).await;
            // The place is free for others at once; the rest of the body is
            // read and dropped (for a while) so the client, still sending,
            // reads the refusal instead of a reset connection.
            drop(place);
            if !matches!(refusal, ApiError::Timeout(_)) {
                drain(&mut multipart).await;
            }
            return Err(refusal);
        }
    };
    let created_ms = now_ms();
    let model_name = received.model.info.name.clone();
    state.store.insert_run(&NewRun {
        id: &id,
        model: &model_name,
        model_sha256: &received.model.sha256,
        params: &received.job.run,
        frames: &received.frames,
        created_ms,
    })?;
    received.keep();
    let Received { model, frames, job, early, .. } = received;
    let count = frames.len();
    let sources = frames.iter().map(|f| state.store.frame_source(&id, f)).collect();
    state.runner.start(place, RunSpec { id: id.clone(), model, sources, job, early });
    let location = format!("/api/audits/{id}");
    let accepted = Accepted { id, status: RunStatus::Queued, frames: count, events: format!("{location}/events") };
    let mut response = (StatusCode::ACCEPTED, Json(accepted)).into_response();
    if let Ok(v) = HeaderValue::from_str(&location) {
        response.headers_mut().insert(header::LOCATION, v);
    }
    Ok(response)
}

/// The longest a refused upload's remaining body is read for.
const DRAIN_FOR: Duration = Duration::from_secs(30);

/// Reads and drops what is left of a multipart body, for at most [`DRAIN_FOR`].
async fn drain(multipart: &mut Multipart) {
    let skip = async {
        while let Ok(Some(mut field)) = multipart.next_field().await {
            while let Ok(Some(_)) = field.chunk().await {}
        }
    };
    let _ = tokio::time::timeout(DRAIN_FOR, skip).await;
}

/// The queue's refusal.
fn queue_full() -> ApiError {
    ApiError::Busy { message: "the audit queue is full; retry later".into(), retry_after_s: 10 }
}

pub(super) async fn list_audits(State(state): Api) -> Result<Json<Vec<RunInfo>>, ApiError> {
    let store = Arc::clone(&state.store);
    Ok(Json(blocking(move || store.runs()).await??))
}

pub(super) async fn show_audit(State(state): Api, Path(id): Path<String>) -> Result<Json<RunDetail>, ApiError> {
    check_id(&id)?;
    let store = Arc::clone(&state.store);
    let detail = blocking(move || -> Result<_, ApiError> {
        let Some(run) = store.run(&id)? else { return Err(ApiError::NotFound(format!("no audit run `{id}`"))) };
        let files = store.frames(&id)?.iter().map(super::store::StoredFrame::info).collect();
        let reports = report_names(&store.report_dir(&id));
        Ok(RunDetail { run, files, reports })
    })
    .await??;
    Ok(Json(detail))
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

pub(super) async fn report_file(State(state): Api, Path((id, name)): Path<(String, String)>) -> Result<Response, ApiError> {
    check_id(&id)?;
    if !report_name_ok(&name) {
        return Err(ApiError::NotFound(format!("no report file `{}` for run `{id}`", clip(&name, 60))));
    }
    // The name is one of the directory's own entries, never a client path.
    let dir = state.store.report_dir(&id);
    let found = report_names(&dir).into_iter().find(|n| *n == name);
    let Some(name) = found else { return Err(ApiError::NotFound(format!("no report file `{name}` for run `{id}`"))) };
    let bytes = tokio::fs::read(dir.join(&name)).await.map_err(ApiError::internal)?;
    let kind = if has_extension(&name, "svg") { "image/svg+xml" } else { "text/markdown; charset=utf-8" };
    Ok(([(header::CONTENT_TYPE, kind)], bytes).into_response())
}

pub(super) async fn delete_audit(State(state): Api, Path(id): Path<String>) -> Result<StatusCode, ApiError> {
    check_id(&id)?;
    // A running run is stopped and waited for first: deleting under it would
    // leave its report files behind and its last writes failing.
    state.runner.stop_for_delete(&id).await;
    let store = Arc::clone(&state.store);
    let missing = ApiError::NotFound(format!("no audit run `{id}`"));
    let deleted = blocking(move || store.delete(&id)).await??;
    if deleted { Ok(StatusCode::NO_CONTENT) } else { Err(missing) }
}

/// The answer to a resume.
#[derive(Debug, serde::Serialize)]
struct Resumed {
    id: String,
    status: RunStatus,
}

/// `POST /api/audits/{id}/resume`: re-queues an interrupted run. The audit
/// is recomputed from its stored uploads (it is deterministic); the events
/// already stored stay as they were, so streams continue where they left.
pub(super) async fn resume_audit(State(state): Api, Path(id): Path<String>) -> Result<Response, ApiError> {
    check_id(&id)?;
    let store = Arc::clone(&state.store);
    let rid = id.clone();
    let (run, frames, audited_with) = blocking(move || -> Result<_, ApiError> {
        let Some(run) = store.run(&rid)? else { return Err(ApiError::NotFound(format!("no audit run `{rid}`"))) };
        Ok((run, store.frames(&rid)?, store.model_sha256(&rid)?))
    })
    .await??;
    if run.status != RunStatus::Interrupted {
        return Err(ApiError::NotInterrupted(format!("run `{id}` is {}; only interrupted runs resume", run.status.name())));
    }
    let catalog = Arc::clone(&state.catalog);
    let model_name = run.model.clone();
    let model = blocking(move || catalog.find_current(&model_name)).await??;
    // The records stored so far are the head's of then: another head would
    // finish the run with a second one's plans under the first one's name.
    if let Some(then) = audited_with.filter(|then| *then != model.sha256) {
        return Err(ApiError::ModelChanged(format!(
            "model `{}` has changed since run `{id}` was audited with it (SHA-256 {} then, {} now): resuming would mix two heads' \
             records; upload the frames again as a new run",
            run.model,
            &then[..12.min(then.len())],
            &model.sha256[..12]
        )));
    }
    let job = AuditJob { run: run.params, limits: state.limits.frame_limits() };
    let Some(place) = state.runner.try_reserve() else { return Err(queue_full()) };
    let sources = frames.iter().map(|f| state.store.frame_source(&id, f)).collect();
    let spec = RunSpec { id: id.clone(), model, sources, job, early: EarlyStart::default() };
    // The status read above may be stale: another resume may have started
    // the run since, or finished it, or a delete removed it.
    if !state.runner.resume(place, spec)? {
        return Err(ApiError::NotInterrupted(format!("run `{id}` was resumed or deleted meanwhile; only interrupted runs resume")));
    }
    Ok((StatusCode::ACCEPTED, Json(Resumed { id, status: RunStatus::Queued })).into_response())
}

/// `GET /api/audits/{id}/audit.jsonl`: the run's frame records, one per
/// line, exactly as `cadet audit` writes them.
pub(super) async fn audit_jsonl(State(state): Api, Path(id): Path<String>) -> Result<Response, ApiError> {
    check_id(&id)?;
    let store = Arc::clone(&state.store);
    let text = blocking(move || -> Result<String, ApiError> {
        if store.status(&id)?.is_none() {
            return Err(ApiError::NotFound(format!("no audit run `{id}`")));
        }
        let mut out = String::new();
        let mut after = 0;
        loop {
            let batch = store.events_after(&id, after, 1024)?;
            let Some(last) = batch.last() else { break };
            after = last.seq;
            for e in batch.iter().filter(|e| e.kind == EventKind::Frame) {
                out.push_str(&e.data);
                out.push('\n');
            }
        }
        Ok(out)
    })
    .await??;
    Ok(([(header::CONTENT_TYPE, "application/x-ndjson")], text).into_response())
}

/// An event id as a client sends it (`Last-Event-ID`, `?after=`): a whole
/// number the store can hold (ids are SQLite integers, below 2^63).
fn event_id(text: &str, what: &str) -> Result<u64, ApiError> {
    let text = text.trim();
    // Digits only: `+5` parses as a u64 but is no id the server wrote.
    let digits = !text.is_empty() && text.bytes().all(|b| b.is_ascii_digit());
    match text.parse::<u64>() {
        Ok(id) if digits && i64::try_from(id).is_ok() => Ok(id),
        Ok(_) if digits => {
            Err(ApiError::InvalidLastEventId(format!("{what} `{}` is out of range: event ids are 0 to {}", clip(text, 40), i64::MAX)))
        }
        _ => Err(ApiError::InvalidLastEventId(format!("{what} must be an event id (a whole number), not `{}`", clip(text, 40)))),
    }
}

/// Where a stream resumes: after `Last-Event-ID` (SSE clients), else after
/// `?after=` (NDJSON clients), else from the start. Other query keys are ignored.
fn resume_after(headers: &HeaderMap, query: Option<&str>) -> Result<u64, ApiError> {
    if let Some(v) = headers.get("last-event-id") {
        let text = v.to_str().map_err(|_| ApiError::InvalidLastEventId("Last-Event-ID must be an event id (a whole number)".into()))?;
        return event_id(text, "Last-Event-ID");
    }
    let after = query.into_iter().flat_map(|q| q.split('&')).find_map(|pair| pair.strip_prefix("after="));
    after.map_or(Ok(0), |text| event_id(text, "`after`"))
}

/// What a stream sends: a stored event, or a notice that is not part of
/// the run's stored stream (so it has no id and does not move resumption).
enum Item {
    Stored(StoredEvent),
    Notice(StreamError),
}

/// A fatal notice that ends a stream.
fn notice(code: ErrorCode, message: impl Into<String>) -> Item {
    Item::Notice(StreamError { code, frame: None, message: message.into(), fatal: true })
}

/// `GET /api/audits/{id}/events`: the run's stream from the start (or
/// after `Last-Event-ID` / `?after=`), live until the run ends.
pub(super) async fn events(
    State(state): Api,
    Path(id): Path<String>,
    RawQuery(query): RawQuery,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    check_id(&id)?;
    let after = resume_after(&headers, query.as_deref())?;
    if status_of(&state, &id).await?.is_none() {
        return Err(ApiError::NotFound(format!("no audit run `{id}`")));
    }
    let ndjson = headers.get(header::ACCEPT).and_then(|v| v.to_str().ok()).is_some_and(|a| a.contains("application/x-ndjson"));
    let (tx, rx) = mpsc::channel::<Item>(64);
    tokio::spawn(forward(Arc::clone(&state), id, after, tx));
    let items = futures_util::stream::unfold(rx, |mut rx| async move { rx.recv().await.map(|item| (item, rx)) });
    if ndjson {
        let lines = items.map(|item| {
            let line = match item {
                Item::Stored(e) => ndjson_line(e.kind, Some(e.seq), &e.data),
                Item::Notice(n) => ndjson_line(EventKind::Error, None, &notice_json(&n)),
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
            Item::Stored(e) => Event::default().event(e.kind.name()).id(e.seq.to_string()).data(e.data),
            Item::Notice(n) => Event::default().event(EventKind::Error.name()).data(notice_json(&n)),
        })
    });
    Ok(Sse::new(sse).keep_alive(KeepAlive::new().interval(Duration::from_secs(15))).into_response())
}

/// A notice's data (a struct of strings and a bool: it always serialises).
fn notice_json(notice: &StreamError) -> String {
    serde_json::to_string(notice).unwrap_or_default()
}

/// Reads the store off the async runtime (its one connection may be busy
/// committing a run's events); a store failure is logged as it becomes an
/// [`ApiError`].
async fn read_store<T: Send + 'static>(
    state: &ApiState,
    read: impl FnOnce(&Store) -> Result<T, StoreError> + Send + 'static,
) -> Result<T, ApiError> {
    let store = Arc::clone(&state.store);
    blocking(move || read(&store)).await?.map_err(ApiError::from)
}

/// Run `id`'s stored status ([`read_store`]).
async fn status_of(state: &ApiState, id: &str) -> Result<Option<RunStatus>, ApiError> {
    let id = id.to_string();
    read_store(state, move |store| store.status(&id)).await
}

/// Sends the stored events after `after`, then each new one as the run
/// commits it, until the run is final, the client leaves or the server stops.
async fn forward(state: Arc<ApiState>, id: String, mut after: u64, tx: mpsc::Sender<Item>) {
    let mut shutdown = state.shutdown.clone();
    // Subscribe before reading, so no event committed in between is missed.
    let mut live = state.runner.live(&id).map(|l| l.events.subscribe());
    // The run's final event and final status commit together, possibly
    // between the read of the events and the read of the status: a final
    // status sends the client back for one last read of the events.
    let mut final_seen = false;
    loop {
        let run = id.clone();
        let batch = match read_store(&state, move |store| store.events_after(&run, after, 256)).await {
            Ok(b) => b,
            Err(e) => {
                let _ = tx.send(notice(ErrorCode::Internal, e.message())).await;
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
        match status_of(&state, &id).await {
            Ok(None) => {
                let _ = tx.send(notice(ErrorCode::Deleted, "the run was deleted")).await;
                return;
            }
            Ok(Some(RunStatus::Interrupted)) => {
                let message = format!("the server stopped during this run; POST /api/audits/{id}/resume continues it");
                let _ = tx.send(notice(ErrorCode::Interrupted, message)).await;
                return;
            }
            Ok(Some(s)) if s.is_final() => {
                if final_seen {
                    return;
                }
                final_seen = true;
                continue;
            }
            Ok(Some(_)) => {}
            // Logged where it became an ApiError (`ApiError::internal`); the
            // client is told, as for a failed read of the events above,
            // rather than seeing the stream end without a summary.
            Err(e) => {
                let _ = tx.send(notice(ErrorCode::Internal, e.message())).await;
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
