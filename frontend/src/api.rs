//! The audit server's API (DESIGN.md section 2, "Server API"), the only
//! place the page talks to a server: the fetch calls (and the upload's
//! `XMLHttpRequest`, for its progress), each sending the
//! bearer token kept in `sessionStorage`, and the NDJSON event stream cut
//! into lines. The wire types are `cadet-api`'s, the server's own.
//!
//! The event stream is read with `fetch` and a `ReadableStream` reader
//! rather than `EventSource`, because `EventSource` cannot send an
//! `Authorization` header. Lines are cut on bytes (a `\n` never occurs
//! inside a UTF-8 sequence), so a character split across two chunks is
//! decoded whole.

use cadet_api::{Accepted, ErrorBody, ModelInfo, RunDetail, RunInfo};
use wasm_bindgen::JsCast;
use wasm_bindgen::prelude::*;
use wasm_bindgen_futures::JsFuture;

/// The API's root, relative to the page, so a server mounted under a
/// prefix works unchanged.
const API: &str = "api";

/// Why a request got no answer, when the browser gives no reason.
const NO_ANSWER: &str = "no answer came (the server is not running or not reachable, or it closed the connection)";

/// Where the token lives: the tab's session only, never the disk.
const TOKEN_KEY: &str = "cadet-token";

/// A failed request, in words for the page.
#[derive(Debug, Clone, PartialEq)]
pub struct ApiError {
    /// HTTP status; 0 when no answer came (network) or it was unreadable.
    pub status: u16,
    pub code: String,
    pub message: String,
    /// From `Retry-After` (503 busy).
    pub retry_after_s: Option<u32>,
}

impl ApiError {
    fn network(what: &str, e: &JsValue) -> Self {
        let detail = e
            .dyn_ref::<js_sys::Error>()
            .map(|e| String::from(e.message()))
            .or_else(|| e.as_string())
            .unwrap_or_else(|| String::from("no answer"));
        let code = if e.dyn_ref::<js_sys::Error>().is_some_and(|e| e.name() == "AbortError") { "aborted" } else { "network" };
        Self { status: 0, code: code.into(), message: format!("{what}: {detail}"), retry_after_s: None }
    }

    /// The server's JSON error body, or the status and the start of the
    /// body when it is not one (a proxy's page, an old server).
    pub fn from_body(status: u16, body: &str, retry_after_s: Option<u32>) -> Self {
        if let Ok(b) = serde_json::from_str::<ErrorBody>(body) {
            return Self { status, code: String::from(b.error.code.as_str()), message: b.error.message, retry_after_s };
        }
        let start: String = body.trim().chars().take(200).collect();
        let message = if start.is_empty() {
            format!("the server answered HTTP {status} without a message")
        } else {
            format!("the server answered HTTP {status}: {start}")
        };
        Self { status, code: String::from("http"), message, retry_after_s }
    }

    pub fn unauthorized(&self) -> bool {
        self.status == 401
    }

    pub fn aborted(&self) -> bool {
        self.code == "aborted"
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)?;
        if let Some(s) = self.retry_after_s {
            write!(f, " (the server asks to retry in {s} s)")?;
        }
        Ok(())
    }
}

impl std::error::Error for ApiError {}

// ---------------------------------------------------------------- lines

/// Cuts a byte stream into lines, whatever the chunk boundaries.
#[derive(Debug, Default, Clone)]
pub struct LineSplitter {
    pending: Vec<u8>,
}

impl LineSplitter {
    /// The complete, non-blank lines `chunk` finishes (without `\n` or `\r`).
    pub fn push(&mut self, chunk: &[u8]) -> Vec<String> {
        let mut lines = Vec::new();
        let mut rest = chunk;
        while let Some(k) = rest.iter().position(|&b| b == b'\n') {
            self.pending.extend_from_slice(&rest[..k]);
            rest = &rest[k + 1..];
            let line = std::mem::take(&mut self.pending);
            if let Some(text) = decode(&line) {
                lines.push(text);
            }
        }
        self.pending.extend_from_slice(rest);
        lines
    }

    /// The last line when the stream ended without a newline.
    pub fn finish(&mut self) -> Option<String> {
        let line = std::mem::take(&mut self.pending);
        decode(&line)
    }
}

fn decode(line: &[u8]) -> Option<String> {
    let text = String::from_utf8_lossy(line);
    let text = text.trim_end_matches('\r');
    (!text.trim().is_empty()).then(|| text.to_string())
}

// ---------------------------------------------------------------- token

fn session() -> Option<web_sys::Storage> {
    web_sys::window()?.session_storage().ok()?
}

/// The bearer token of this tab, if one was entered.
pub fn token() -> Option<String> {
    session()?.get_item(TOKEN_KEY).ok()?.filter(|t| !t.is_empty())
}

/// Keeps (or, with `None`, forgets) the token for this tab.
pub fn set_token(token: Option<&str>) {
    let Some(s) = session() else { return };
    let _ = match token.map(str::trim).filter(|t| !t.is_empty()) {
        Some(t) => s.set_item(TOKEN_KEY, t),
        None => s.remove_item(TOKEN_KEY),
    };
}

// ---------------------------------------------------------------- requests

/// The `Authorization` value of the kept token, if any.
fn bearer() -> Option<String> {
    token().map(|t| format!("Bearer {t}"))
}

/// Seconds from a `Retry-After` header, as read (503 busy).
fn retry_after_s(header: Result<Option<String>, JsValue>) -> Option<u32> {
    header.ok().flatten().and_then(|v| v.trim().parse().ok())
}

/// Sends one request; a non-2xx answer becomes an [`ApiError`] read from its body.
async fn send(
    method: &str,
    path: &str,
    body: Option<&JsValue>,
    accept: &str,
    signal: Option<&web_sys::AbortSignal>,
) -> Result<web_sys::Response, ApiError> {
    let what = format!("{method} {API}/{path}");
    let fail = |e: JsValue| ApiError::network(&format!("could not reach the server ({what})"), &e);
    let init = web_sys::RequestInit::new();
    init.set_method(method);
    let headers = web_sys::Headers::new().map_err(fail)?;
    headers.set("Accept", accept).map_err(fail)?;
    if let Some(b) = bearer() {
        headers.set("Authorization", &b).map_err(fail)?;
    }
    init.set_headers(&headers);
    if let Some(b) = body {
        init.set_body(b);
    }
    init.set_signal(signal);
    let window = web_sys::window().ok_or_else(|| fail(JsValue::from_str("no window")))?;
    let answer = JsFuture::from(window.fetch_with_str_and_init(&format!("{API}/{path}"), &init)).await.map_err(fail)?;
    let response: web_sys::Response = answer.dyn_into().map_err(fail)?;
    if response.ok() {
        return Ok(response);
    }
    let retry = retry_after_s(response.headers().get("Retry-After"));
    let text = read_text(&response).await.unwrap_or_default();
    Err(ApiError::from_body(response.status(), &text, retry))
}

async fn read_text(response: &web_sys::Response) -> Result<String, ApiError> {
    let fail = |e: JsValue| ApiError::network("reading the answer", &e);
    let promise = response.text().map_err(fail)?;
    JsFuture::from(promise).await.map_err(fail)?.as_string().ok_or_else(|| fail(JsValue::from_str("not text")))
}

async fn get_text(path: &str) -> Result<String, ApiError> {
    let response = send("GET", path, None, "application/json", None).await?;
    read_text(&response).await
}

fn from_json<T: serde::de::DeserializeOwned>(path: &str, text: &str) -> Result<T, ApiError> {
    serde_json::from_str(text).map_err(|e| unreadable(path, &e))
}

fn unreadable(path: &str, e: &serde_json::Error) -> ApiError {
    ApiError {
        status: 200,
        code: String::from("unreadable"),
        message: format!("the answer of GET {API}/{path} is not what this page expects ({e})"),
        retry_after_s: None,
    }
}

async fn get_json<T: serde::de::DeserializeOwned>(path: &str) -> Result<T, ApiError> {
    from_json(path, &get_text(path).await?)
}

/// `GET /api/models`.
pub async fn models() -> Result<Vec<ModelInfo>, ApiError> {
    get_json("models").await
}

/// `GET /api/audits`, newest first.
pub async fn runs() -> Result<Vec<RunInfo>, ApiError> {
    get_json("audits").await
}

/// `GET /api/audits/{id}`: the run, its frame files and its report files.
pub async fn run(id: &str) -> Result<RunDetail, ApiError> {
    let path = format!("audits/{}", encode(id));
    RunDetail::from_json(&get_text(&path).await?).map_err(|e| unreadable(&path, &e))
}

/// `POST /api/audits`: the model, the parameters (JSON text) and one
/// `frames` part per file, named as the user's file. Sent with
/// `XMLHttpRequest`, the one browser request whose upload reports its
/// progress (`fetch` has none): `on_progress(sent_bytes, total_bytes)` as
/// the body goes out.
pub async fn start(
    model: &str,
    params_json: &str,
    files: &[(String, web_sys::File)],
    on_progress: impl Fn(f64, f64) + 'static,
) -> Result<Accepted, ApiError> {
    let fail = |e: JsValue| ApiError::network("preparing the upload", &e);
    let form = web_sys::FormData::new().map_err(fail)?;
    // The model first: the server then checks each frame against it as it arrives.
    form.append_with_str("model", model).map_err(fail)?;
    form.append_with_str("params", params_json).map_err(fail)?;
    for (name, file) in files {
        form.append_with_blob_and_filename("frames", file, name).map_err(fail)?;
    }
    let request = web_sys::XmlHttpRequest::new().map_err(fail)?;
    request.open("POST", &format!("{API}/audits")).map_err(fail)?;
    request.set_request_header("Accept", "application/json").map_err(fail)?;
    if let Some(b) = bearer() {
        request.set_request_header("Authorization", &b).map_err(fail)?;
    }
    let progress = Closure::<dyn Fn(web_sys::ProgressEvent)>::new(move |e: web_sys::ProgressEvent| {
        if e.length_computable() {
            on_progress(e.loaded(), e.total());
        }
    });
    request.upload().map_err(fail)?.set_onprogress(Some(progress.as_ref().unchecked_ref()));
    // Settles when the answer has come (load) or none will (error, abort).
    let answered = js_sys::Promise::new(&mut |resolve, reject| {
        request.set_onload(Some(&resolve));
        request.set_onerror(Some(&reject));
        request.set_onabort(Some(&reject));
    });
    request.send_with_opt_form_data(Some(&form)).map_err(fail)?;
    let sent = JsFuture::from(answered).await;
    drop(progress);
    // The error event carries no words of its own (fetch said "Failed to fetch").
    sent.map_err(|_| ApiError::network("could not reach the server (POST api/audits)", &JsValue::from_str(NO_ANSWER)))?;
    let unreadable = |e: JsValue| ApiError::network("reading the answer", &e);
    let status = request.status().map_err(unreadable)?;
    let text = request.response_text().map_err(unreadable)?.unwrap_or_default();
    if !(200..300).contains(&status) {
        let retry = retry_after_s(request.get_response_header("Retry-After"));
        return Err(ApiError::from_body(status, &text, retry));
    }
    serde_json::from_str(&text).map_err(|e| ApiError {
        status,
        code: String::from("unreadable"),
        message: format!("the server accepted the audit but its answer is unreadable ({e})"),
        retry_after_s: None,
    })
}

/// `DELETE /api/audits/{id}`.
pub async fn delete(id: &str) -> Result<(), ApiError> {
    send("DELETE", &format!("audits/{}", encode(id)), None, "application/json", None).await.map(drop)
}

/// `POST /api/audits/{id}/resume` (interrupted runs).
pub async fn resume(id: &str) -> Result<(), ApiError> {
    send("POST", &format!("audits/{}/resume", encode(id)), None, "application/json", None).await.map(drop)
}

/// A report file's text (`flags_0.svg`, `summary.md`), or the run's audit.jsonl.
pub async fn run_file(id: &str, name: &str) -> Result<String, ApiError> {
    let path = if name == "audit.jsonl" {
        format!("audits/{}/audit.jsonl", encode(id))
    } else {
        format!("audits/{}/files/{}", encode(id), encode(name))
    };
    let response = send("GET", &path, None, "*/*", None).await?;
    read_text(&response).await
}

fn encode(s: &str) -> String {
    String::from(js_sys::encode_uri_component(s))
}

/// An open NDJSON event stream of one run.
#[derive(Debug)]
pub struct EventStream {
    reader: web_sys::ReadableStreamDefaultReader,
    lines: LineSplitter,
    done: bool,
}

impl EventStream {
    /// `GET /api/audits/{id}/events?after=…` as NDJSON; `signal` aborts it.
    pub async fn open(id: &str, after: u64, signal: &web_sys::AbortSignal) -> Result<Self, ApiError> {
        let path = format!("audits/{}/events?after={after}", encode(id));
        let response = send("GET", &path, None, "application/x-ndjson", Some(signal)).await?;
        let fail = |e: JsValue| ApiError::network("opening the event stream", &e);
        let body = response.body().ok_or_else(|| fail(JsValue::from_str("the answer has no body")))?;
        let reader = body.get_reader().dyn_into::<web_sys::ReadableStreamDefaultReader>().map_err(|e| fail(e.into()))?;
        Ok(Self { reader, lines: LineSplitter::default(), done: false })
    }

    /// The lines of the next chunk (possibly none), or `None` once the
    /// server has closed the stream.
    pub async fn next_lines(&mut self) -> Result<Option<Vec<String>>, ApiError> {
        if self.done {
            return Ok(None);
        }
        let fail = |e: JsValue| ApiError::network("the event stream broke", &e);
        let result = JsFuture::from(self.reader.read()).await;
        // A broken stream is errored for good: there is nothing to cancel.
        self.done = result.is_err();
        let result = result.map_err(fail)?;
        let result: web_sys::ReadableStreamReadResult = result.unchecked_into();
        if result.get_done().unwrap_or(false) {
            self.done = true;
            return Ok(Some(self.lines.finish().into_iter().collect()));
        }
        let bytes = js_sys::Uint8Array::new(&result.get_value()).to_vec();
        Ok(Some(self.lines.push(&bytes)))
    }
}

impl Drop for EventStream {
    fn drop(&mut self) {
        if !self.done {
            // Tell the server this client left, so it stops forwarding. The
            // promise is awaited so a refusal is not an unhandled rejection.
            let cancelled = JsFuture::from(self.reader.cancel());
            wasm_bindgen_futures::spawn_local(async move {
                let _ = cancelled.await;
            });
        }
    }
}
