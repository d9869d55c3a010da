//! The audit API in-process (`tower::ServiceExt::oneshot` on the router):
//! every route, every error, the stored stream and its equality with
//! `cadet audit`.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use cadet_server::server::{ApiState, app, open_api};
use cadet_server::settings::{Device, EngineSettings, Limits, ServeSettings};
use http_body_util::BodyExt;
use serde_json::Value;
use tower::ServiceExt;

use crate::{Multipart, audit_planted, padded, planted_frames, repo, temp_dir};

fn settings(data: &Path) -> ServeSettings {
    ServeSettings {
        addr: "127.0.0.1:0".parse().unwrap(),
        static_dir: data.join("static"),
        token: None,
        models: vec![repo("fixtures")],
        data: data.to_path_buf(),
        engine: EngineSettings { ort_library: None, intra_threads: 1, device: Device::Cpu },
        workers: 2,
        jobs: 1,
        queue: 2,
        limits: Limits {
            max_upload_bytes: 8 << 20,
            max_frame_bytes: 1 << 20,
            max_frames: 20,
            max_agents: 1024,
            request_timeout: Duration::from_secs(30),
            upload_timeout: Duration::from_secs(60),
            header_timeout: Duration::from_secs(10),
            min_upload_bytes_per_s: 64 << 10,
        },
        cors_origins: Vec::new(),
        shutdown_grace: Duration::from_secs(1),
    }
}

pub(crate) struct Harness {
    router: Router,
    state: Arc<ApiState>,
    pub(crate) data: PathBuf,
    _stop: tokio::sync::watch::Sender<bool>,
}

pub(crate) fn harness(name: &str, tweak: impl FnOnce(&mut ServeSettings)) -> Harness {
    let data = temp_dir(name);
    let mut s = settings(&data);
    tweak(&mut s);
    let (stop, shutdown) = tokio::sync::watch::channel(false);
    let state = open_api(&s, shutdown).unwrap();
    let router = app(&s.static_dir, Some(Arc::clone(&state)), &s.cors_origins);
    Harness { router, state, data, _stop: stop }
}

pub(crate) struct Reply {
    pub(crate) status: StatusCode,
    pub(crate) headers: header::HeaderMap,
    pub(crate) body: Vec<u8>,
}

impl Reply {
    pub(crate) fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.body)))
    }
    pub(crate) fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
    /// Asserts the one error shape and returns its code.
    pub(crate) fn error_code(&self) -> String {
        let v = self.json();
        assert!(v["error"]["message"].as_str().is_some_and(|m| !m.is_empty()), "no message: {v}");
        v["error"]["code"].as_str().unwrap().to_string()
    }
    /// The error's message.
    pub(crate) fn error_message(&self) -> String {
        self.json()["error"]["message"].as_str().unwrap().to_string()
    }
}

/// The files a refusal of several frame files names, a line each after the first.
fn refused_files(message: &str) -> Vec<&str> {
    message.lines().skip(1).map(|l| l.split('`').nth(1).unwrap()).collect()
}

impl Harness {
    async fn send(&self, request: Request<Body>) -> Reply {
        let response = self.router.clone().oneshot(request).await.unwrap();
        let status = response.status();
        let headers = response.headers().clone();
        let body = tokio::time::timeout(Duration::from_secs(60), response.into_body().collect()).await.expect("body within 60 s");
        Reply { status, headers, body: body.unwrap().to_bytes().to_vec() }
    }
    pub(crate) async fn get(&self, uri: &str) -> Reply {
        self.send(Request::get(uri).body(Body::empty()).unwrap()).await
    }
    pub(crate) async fn post(&self, form: Multipart) -> Reply {
        let request =
            Request::post("/api/audits").header(header::CONTENT_TYPE, form.content_type()).body(Body::from(form.finish())).unwrap();
        self.send(request).await
    }
    /// The whole NDJSON stream of a run (it ends with the run).
    pub(crate) async fn stream(&self, id: &str, after: Option<u64>) -> Vec<Value> {
        let uri = match after {
            Some(a) => format!("/api/audits/{id}/events?after={a}"),
            None => format!("/api/audits/{id}/events"),
        };
        let reply = self.send(Request::get(uri).header(header::ACCEPT, "application/x-ndjson").body(Body::empty()).unwrap()).await;
        assert_eq!(reply.status, StatusCode::OK, "{}", reply.text());
        reply.text().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
    }
    fn uploads_left(&self) -> usize {
        std::fs::read_dir(self.data.join("uploads")).unwrap().count()
    }
}

fn frames_form(model: &str, files: &[PathBuf]) -> Multipart {
    let mut form = Multipart::new().text("model", model);
    for f in files {
        form = form.file("frames", f.file_name().unwrap().to_str().unwrap(), &std::fs::read(f).unwrap());
    }
    form
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_streams_the_same_records_as_cadet_audit_and_is_kept() {
    let h = harness("api-run", |_| {});
    assert_eq!(h.get("/healthz").await.status, StatusCode::OK);

    let models = h.get("/api/models").await;
    assert_eq!(models.status, StatusCode::OK);
    let names: Vec<String> = models.json().as_array().unwrap().iter().map(|m| m["name"].as_str().unwrap().to_string()).collect();
    assert_eq!(names, ["boxes_head", "planted_head", "sparsedrive_head"], "the fixture heads that break the contract are not offered");
    let listed = models.json();
    let planted = listed.as_array().unwrap().iter().find(|m| m["name"] == "planted_head").unwrap();
    assert_eq!(planted["plan_format"], "plan");
    assert_eq!(planted["query_dim"], 16);
    assert!(planted["inputs"].as_array().unwrap().iter().any(|p| p["name"] == "agent_padding_mask" && p["dtype"] == "bool"));

    let files = planted_frames();
    let reply = h.post(frames_form("planted_head", &files).text("params", r#"{"theta": 0.5, "removal": "mask"}"#)).await;
    assert_eq!(reply.status, StatusCode::ACCEPTED, "{}", reply.text());
    let id = reply.json()["id"].as_str().unwrap().to_string();
    assert_eq!(reply.headers[header::LOCATION], format!("/api/audits/{id}").as_str());

    let events = h.stream(&id, None).await;
    let ids: Vec<u64> = events.iter().map(|e| e["id"].as_u64().unwrap()).collect();
    assert_eq!(ids, (1..=ids.len() as u64).collect::<Vec<_>>(), "ids count up from 1");
    let kinds: Vec<&str> = events.iter().map(|e| e["type"].as_str().unwrap()).collect();
    assert_eq!(kinds.iter().filter(|k| **k == "frame").count(), files.len());
    assert_eq!(kinds.last(), Some(&"summary"));
    assert_eq!(events[0]["data"], serde_json::json!({"phase": "ablation", "done": 0, "total": files.len()}));

    // The frame events are exactly cadet audit's audit.jsonl lines.
    let out = temp_dir("api-run-cli");
    audit_planted(&repo("fixtures/frames/planted"), &out);
    let expected: Vec<Value> =
        std::fs::read_to_string(out.join("audit.jsonl")).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let streamed: Vec<Value> = events.iter().filter(|e| e["type"] == "frame").map(|e| e["data"].clone()).collect();
    assert_eq!(streamed, expected);
    let jsonl = h.get(&format!("/api/audits/{id}/audit.jsonl")).await;
    assert_eq!(jsonl.text(), std::fs::read_to_string(out.join("audit.jsonl")).unwrap());
    // The summary has summary.json's keys and counts (timings differ run to run).
    let cli_summary: Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let summary = &events.last().unwrap()["data"];
    let keys = |v: &Value| v.as_object().unwrap().keys().cloned().collect::<Vec<_>>();
    assert_eq!(keys(summary), keys(&cli_summary));
    for k in ["frames", "agents", "influence_ratio", "flags_per_frame", "csi_rho", "open_loop", "internal"] {
        assert_eq!(summary[k], cli_summary[k], "summary key {k}");
    }

    // Resuming mid-stream: after id k, the rest and nothing else.
    let tail = h.stream(&id, Some(5)).await;
    assert_eq!(tail.len(), events.len() - 5);
    assert_eq!(tail[0], events[5]);
    let sse = h.send(Request::get(format!("/api/audits/{id}/events")).header("last-event-id", "7").body(Body::empty()).unwrap()).await;
    assert_eq!(sse.headers[header::CONTENT_TYPE], "text/event-stream");
    let sse_text = sse.text();
    assert!(sse_text.starts_with("event: ") && sse_text.contains("id: 8\n") && !sse_text.contains("id: 7\n"), "{sse_text}");
    assert!(sse_text.contains("event: summary"));
    let bad = h.send(Request::get(format!("/api/audits/{id}/events")).header("last-event-id", "seven").body(Body::empty()).unwrap()).await;
    assert_eq!((bad.status, bad.error_code().as_str()), (StatusCode::BAD_REQUEST, "invalid_last_event_id"));

    // Status, history, report files.
    let run = h.get(&format!("/api/audits/{id}")).await.json();
    assert_eq!(run["status"], "done");
    assert_eq!(run["model"], "planted_head");
    assert_eq!(run["params"]["theta"], 0.5);
    assert_eq!(run["params"]["min_score"], 0.25, "the real-frame default when the client leaves it out");
    assert_eq!(run["frames"], files.len());
    assert_eq!(run["summary"]["frames"], files.len());
    assert_eq!(run["files"][0]["name"], "frame_000.safetensors");
    let reports: Vec<&str> = run["reports"].as_array().unwrap().iter().map(|r| r.as_str().unwrap()).collect();
    assert!(reports.contains(&"summary.md") && reports.iter().any(|r| Path::new(r).extension().is_some_and(|e| e == "svg")), "{reports:?}");
    let md = h.get(&format!("/api/audits/{id}/files/summary.md")).await;
    assert!(md.status == StatusCode::OK && md.text().starts_with("# CADET audit"));
    for bad_name in ["..%2Fcadet.sqlite3", "cadet.sqlite3", "nope.svg"] {
        assert_eq!(h.get(&format!("/api/audits/{id}/files/{bad_name}")).await.status, StatusCode::NOT_FOUND, "{bad_name}");
    }
    let second = h.post(frames_form("planted_head", &files[..2])).await;
    let second_id = second.json()["id"].as_str().unwrap().to_string();
    h.stream(&second_id, None).await;
    let list = h.get("/api/audits").await.json();
    let listed: Vec<&str> = list.as_array().unwrap().iter().map(|r| r["id"].as_str().unwrap()).collect();
    assert_eq!(listed, [second_id.as_str(), id.as_str()], "newest first");

    // Delete: gone from the list, the stream, the disk.
    let del = h.send(Request::delete(format!("/api/audits/{id}")).body(Body::empty()).unwrap()).await;
    assert_eq!(del.status, StatusCode::NO_CONTENT);
    assert_eq!(h.get(&format!("/api/audits/{id}")).await.status, StatusCode::NOT_FOUND);
    assert_eq!(h.get(&format!("/api/audits/{id}/events")).await.status, StatusCode::NOT_FOUND);
    let again = h.send(Request::delete(format!("/api/audits/{id}")).body(Body::empty()).unwrap()).await;
    assert_eq!((again.status, again.error_message()), (StatusCode::NOT_FOUND, format!("no audit run `{id}`")), "as GET says it");
    assert!(!h.data.join("uploads").join(&id).exists() && !h.data.join("runs").join(&id).exists());
    // A finished run does not resume.
    let resume = h.send(Request::post(format!("/api/audits/{second_id}/resume")).body(Body::empty()).unwrap()).await;
    assert_eq!((resume.status, resume.error_code().as_str()), (StatusCode::CONFLICT, "not_interrupted"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_uploads_get_the_right_status_and_a_clear_message_and_store_nothing() {
    let h = harness("api-bad", |_| {});
    let frame = planted_frames()[0].clone();
    let bytes = std::fs::read(&frame).unwrap();
    let one = |model: &str| Multipart::new().text("model", model).file("frames", "f.safetensors", &bytes);
    let cases: Vec<(&str, Multipart, StatusCode, &str)> = vec![
        ("unknown model", one("nope"), StatusCode::BAD_REQUEST, "unknown_model"),
        ("contract breaker", one("no_mask_head"), StatusCode::BAD_REQUEST, "unknown_model"),
        ("opset before 17", one("old_opset_head"), StatusCode::BAD_REQUEST, "unknown_model"),
        ("traversal", one("../fixtures/planted_head"), StatusCode::BAD_REQUEST, "invalid_model_name"),
        ("absolute path", one("/etc/passwd"), StatusCode::BAD_REQUEST, "invalid_model_name"),
        ("backslashes", one("..\\planted_head"), StatusCode::BAD_REQUEST, "invalid_model_name"),
        ("hidden", one(".planted_head"), StatusCode::BAD_REQUEST, "invalid_model_name"),
        ("no model", Multipart::new().file("frames", "f.safetensors", &bytes), StatusCode::BAD_REQUEST, "missing_model"),
        ("no frames", Multipart::new().text("model", "planted_head"), StatusCode::BAD_REQUEST, "no_frames"),
        ("unknown field", one("planted_head").text("colour", "red"), StatusCode::BAD_REQUEST, "unknown_field"),
        ("theta out of range", one("planted_head").text("params", r#"{"theta": 2}"#), StatusCode::BAD_REQUEST, "invalid_params"),
        ("params not JSON", one("planted_head").text("params", "theta=0.5"), StatusCode::BAD_REQUEST, "invalid_params"),
        ("min_score out of range", one("planted_head").text("params", r#"{"min_score": 1.5}"#), StatusCode::BAD_REQUEST, "invalid_params"),
        ("unknown param", one("planted_head").text("params", r#"{"tehta": 0.5}"#), StatusCode::BAD_REQUEST, "invalid_params"),
        ("unknown removal", one("planted_head").text("params", r#"{"removal": "blur"}"#), StatusCode::BAD_REQUEST, "invalid_params"),
        ("frame for another head", one("sparsedrive_head"), StatusCode::UNPROCESSABLE_ENTITY, "frame_does_not_fit_model"),
        (
            "frame before the model, for another head",
            Multipart::new().file("frames", "f.safetensors", &bytes).text("model", "sparsedrive_head"),
            StatusCode::UNPROCESSABLE_ENTITY,
            "frame_does_not_fit_model",
        ),
        (
            "frame over the frame limit",
            Multipart::new().text("model", "planted_head").file("frames", "big.safetensors", &vec![0u8; (1 << 20) + 1]),
            StatusCode::PAYLOAD_TOO_LARGE,
            "payload_too_large",
        ),
    ];
    let mut cases = cases;
    for entry in std::fs::read_dir(repo("fixtures/malformed")).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_str().unwrap().to_string();
        let form = Multipart::new().text("model", "planted_head").file("frames", &name, &std::fs::read(&path).unwrap());
        cases.push((Box::leak(name.into_boxed_str()), form, StatusCode::BAD_REQUEST, "invalid_frame"));
    }
    for (what, form, status, code) in cases {
        let reply = h.post(form).await;
        assert_eq!(reply.status, status, "{what}: {}", reply.text());
        assert_eq!(reply.error_code(), code, "{what}");
        if code == "invalid_frame" {
            assert!(reply.error_message().contains(what), "{what}: the message names the file");
        }
    }
    // Too many frames, and a body over the limit (declared and streamed).
    let mut many = Multipart::new().text("model", "planted_head");
    for i in 0..21 {
        many = many.file("frames", &format!("f{i}.safetensors"), &padded(&bytes, i));
    }
    assert_eq!(h.post(many).await.status, StatusCode::PAYLOAD_TOO_LARGE);
    let huge = Multipart::new().text("model", "planted_head").file("frames", "huge.safetensors", &vec![1u8; 9 << 20]);
    let reply = h.post(huge).await;
    assert_eq!((reply.status, reply.error_code().as_str()), (StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large"));
    let form = Multipart::new().text("model", "planted_head").file("frames", "huge.safetensors", &vec![1u8; 9 << 20]);
    let chunked = Request::post("/api/audits")
        .header(header::CONTENT_TYPE, form.content_type())
        .body(Body::from_stream(futures_util::stream::iter(
            form.finish().chunks(65536).map(|c| Ok::<_, std::io::Error>(c.to_vec())).collect::<Vec<_>>(),
        )))
        .unwrap();
    let reply = h.send(chunked).await;
    assert_eq!(
        (reply.status, reply.error_code().as_str()),
        (StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large"),
        "streamed body without a length"
    );
    // Not multipart at all.
    let json = h.send(Request::post("/api/audits").header(header::CONTENT_TYPE, "application/json").body(Body::from("{}")).unwrap()).await;
    assert!(json.status.is_client_error());
    assert_eq!(json.error_code(), "invalid_multipart");
    let cut = Multipart::new().text("model", "planted_head").file("frames", "f.safetensors", &bytes);
    let ct = cut.content_type();
    let mut body = cut.finish();
    body.truncate(body.len() / 2);
    let reply = h.send(Request::post("/api/audits").header(header::CONTENT_TYPE, ct).body(Body::from(body)).unwrap()).await;
    assert_eq!((reply.status, reply.error_code().as_str()), (StatusCode::BAD_REQUEST, "invalid_multipart"), "a body cut short");

    // Every refused file is named at once, in body order, not only the
    // first; the good ones are not, and the first refused gives the code.
    let malformed = |name: &str| std::fs::read(repo("fixtures/malformed").join(name)).unwrap();
    let other_head = std::fs::read(repo("fixtures/frames/sparsedrive/frame_000.safetensors")).unwrap();
    let mixed = Multipart::new()
        .text("model", "planted_head")
        .file("frames", "good_1.safetensors", &bytes)
        .file("frames", "cut.safetensors", &malformed("truncated.safetensors"))
        .file("frames", "good_2.safetensors", &padded(&bytes, 1))
        .file("frames", "other_head.safetensors", &other_head)
        .file("frames", "nan.safetensors", &malformed("nan_box.safetensors"));
    let reply = h.post(mixed).await;
    assert_eq!((reply.status, reply.error_code().as_str()), (StatusCode::BAD_REQUEST, "invalid_frame"));
    let message = reply.error_message();
    let lines: Vec<&str> = message.lines().collect();
    assert_eq!(lines[0], "3 frame files were refused:", "{message}");
    assert!(lines[1].starts_with("frame file `cut.safetensors`: "), "{message}");
    assert!(lines[2].starts_with("frame file `other_head.safetensors` does not fit model `planted_head`: "), "{message}");
    assert!(lines[3].starts_with("frame file `nan.safetensors`: ") && lines.len() == 4, "{message}");
    assert!(!message.contains("good_"), "{message}");
    // Frames sent before the model are checked against it when it comes,
    // each named; here the first refused does not fit, so 422.
    let before = Multipart::new()
        .file("frames", "a.safetensors", &other_head)
        .file("frames", "b.safetensors", &bytes)
        .file("frames", "c.safetensors", &padded(&other_head, 1))
        .text("model", "planted_head");
    let reply = h.post(before).await;
    assert_eq!((reply.status, reply.error_code().as_str()), (StatusCode::UNPROCESSABLE_ENTITY, "frame_does_not_fit_model"));
    let message = reply.error_message();
    assert!(message.starts_with("2 frame files were refused:\nframe file `a.safetensors` does not fit"), "{message}");
    assert!(message.contains("\nframe file `c.safetensors` does not fit"), "{message}");
    // A malformed frame after them is refused on arrival, before the model
    // comes, yet listed in body order, and the first one's code is the reply's.
    let interleaved = Multipart::new()
        .file("frames", "a.safetensors", &other_head)
        .file("frames", "b.safetensors", &malformed("truncated.safetensors"))
        .text("model", "planted_head");
    let reply = h.post(interleaved).await;
    assert_eq!(reply.error_code(), "frame_does_not_fit_model");
    let message = reply.error_message();
    assert_eq!(refused_files(&message), ["a.safetensors", "b.safetensors"], "{message}");
    // A malformed frame among those before the model takes no place among
    // the stored ones: the later ones are still checked against the model.
    let malformed_first = Multipart::new()
        .file("frames", "m.safetensors", &malformed("n_zero.safetensors"))
        .file("frames", "p.safetensors", &bytes)
        .file("frames", "s.safetensors", &other_head)
        .text("model", "planted_head");
    let reply = h.post(malformed_first).await;
    assert_eq!((reply.status, reply.error_code().as_str()), (StatusCode::BAD_REQUEST, "invalid_frame"));
    let message = reply.error_message();
    assert_eq!(refused_files(&message), ["m.safetensors", "s.safetensors"], "{message}");
    // Bad parameters before a bad frame are the first problem; after one, the frames are,
    // and the list says why it ends there.
    let params_first = Multipart::new().text("model", "planted_head").text("params", r#"{"theta": 2}"#).file(
        "frames",
        "cut.safetensors",
        &malformed("truncated.safetensors"),
    );
    assert_eq!(h.post(params_first).await.error_code(), "invalid_params");
    let params_after = Multipart::new()
        .text("model", "planted_head")
        .file("frames", "cut.safetensors", &malformed("truncated.safetensors"))
        .text("params", r#"{"theta": 2}"#)
        .file("frames", "nan.safetensors", &malformed("nan_box.safetensors"));
    let reply = h.post(params_after).await;
    assert_eq!(reply.error_code(), "invalid_frame");
    let message = reply.error_message();
    assert!(message.starts_with("frame file `cut.safetensors`: ") && !message.contains("nan.safetensors"), "{message}");
    assert!(message.contains("\nthe upload was not checked further: params: "), "{message}");
    // So does a limit met after a refused frame: the files past it were not checked.
    let mut over = Multipart::new().text("model", "planted_head").file("frames", "cut.safetensors", &malformed("truncated.safetensors"));
    for k in 0..20 {
        over = over.file("frames", &format!("good_{k:02}.safetensors"), &padded(&bytes, k));
    }
    let reply = h.post(over).await;
    let message = reply.error_message();
    assert_eq!(reply.error_code(), "invalid_frame", "{message}");
    assert!(message.ends_with("\nthe upload was not checked further: more than 20 frame files in one run (--max-frames)"), "{message}");
    // A body of bad frames is not read past the 20th refused.
    let mut bad = Multipart::new().text("model", "planted_head");
    for k in 0..20 {
        bad = bad.file("frames", &format!("bad_{k:02}.safetensors"), &malformed("truncated.safetensors"));
    }
    let reply = h.post(bad).await;
    let message = reply.error_message();
    assert!(message.starts_with("20 frame files were refused (the server checks no further than the 20th):\n"), "{message}");
    assert_eq!(message.lines().count(), 21, "{message}");

    // A file with the bytes of an earlier one is refused as its copy (it
    // would count twice in sigma and the summary), a copy of a refused one
    // too; two files of one name refused alike name their place.
    let copies = Multipart::new()
        .text("model", "planted_head")
        .file("frames", "a.safetensors", &bytes)
        .file("frames", "b.safetensors", &padded(&bytes, 1))
        .file("frames", "a_again.safetensors", &bytes);
    let reply = h.post(copies).await;
    assert_eq!((reply.status, reply.error_code().as_str()), (StatusCode::BAD_REQUEST, "invalid_frame"));
    assert_eq!(
        reply.error_message(),
        "frame file `a_again.safetensors` (file 3) has the same bytes as file 1, `a.safetensors`: a frame audited twice would \
         count twice in sigma and the summary; send each frame once"
    );
    let same_names = Multipart::new()
        .text("model", "planted_head")
        .file("frames", "f.safetensors", &malformed("truncated.safetensors"))
        .file("frames", "f.safetensors", &padded(&bytes, 1))
        .file("frames", "f.safetensors", &malformed("truncated.safetensors"))
        .file("frames", "f.safetensors", &malformed("nan_box.safetensors"))
        .file("frames", "f.safetensors", &padded(&malformed("nan_box.safetensors"), 1));
    let message = h.post(same_names).await.error_message();
    let lines: Vec<&str> = message.lines().collect();
    assert_eq!(lines.len(), 5, "{message}");
    assert_eq!(lines[0], "4 frame files were refused:");
    assert!(lines[1].starts_with("frame file `f.safetensors`: ") && !lines[1].contains("(file"), "{message}");
    assert_eq!(
        lines[2],
        "frame file `f.safetensors` (file 3) has the same bytes as file 1, `f.safetensors`: a frame audited twice \
         would count twice in sigma and the summary; send each frame once"
    );
    // Files 4 and 5 differ in their bytes, not in their name or problem.
    let nan = "frame file `f.safetensors`: tensor `agent_boxes` has a NaN";
    assert!(lines[3].starts_with(nan) && lines[3].ends_with(" (file 4)"), "{message}");
    assert!(lines[4].starts_with(nan) && lines[4].ends_with(" (file 5)"), "{message}");

    // Nothing was stored, and the server still audits.
    assert_eq!(h.uploads_left(), 0);
    assert_eq!(h.get("/api/audits").await.json(), serde_json::json!([]));
    let ok = h.post(one("planted_head")).await;
    assert_eq!(ok.status, StatusCode::ACCEPTED);
    let id = ok.json()["id"].as_str().unwrap().to_string();
    assert_eq!(h.stream(&id, None).await.last().unwrap()["type"], "summary");

    // Unknown routes, ids, methods: the same JSON shape.
    assert_eq!(h.get("/api/nothing").await.error_code(), "not_found");
    // `/api/` too is the API's miss, not the workbench's.
    assert_eq!(h.get("/api/").await.error_message(), "no such API route; the routes are listed in the README, section `cadet serve`");
    assert_eq!(h.get("/api/audits/not-an-id").await.error_code(), "not_found");
    assert_eq!(h.get("/api/audits/0123456789abcdef").await.error_code(), "not_found");
    let put = h.send(Request::put("/api/models").body(Body::empty()).unwrap()).await;
    assert_eq!((put.status, put.error_code().as_str()), (StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_answers_503_with_retry_after() {
    let h = harness("api-queue", |s| {
        s.jobs = 1;
        s.queue = 1;
    });
    // Hold both places (one running, one waiting), as two long runs would.
    let held: Vec<_> = (0..2).map(|_| h.state.runner.try_reserve().unwrap()).collect();
    let bytes = std::fs::read(&planted_frames()[0]).unwrap();
    let form = || Multipart::new().text("model", "planted_head").file("frames", "f.safetensors", &bytes);
    let reply = h.post(form()).await;
    assert_eq!((reply.status, reply.error_code().as_str()), (StatusCode::SERVICE_UNAVAILABLE, "busy"));
    assert_eq!(reply.headers[header::RETRY_AFTER], "10");
    assert_eq!(h.uploads_left(), 0, "a refused upload stores nothing");
    drop(held);
    assert_eq!(h.post(form()).await.status, StatusCode::ACCEPTED, "a place is free again");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_token_guards_the_api_but_not_the_page() {
    let h = harness("api-token", |s| s.token = Some("s3cret".into()));
    let reply = h.get("/api/models").await;
    assert_eq!((reply.status, reply.error_code().as_str()), (StatusCode::UNAUTHORIZED, "unauthorized"));
    assert_eq!(reply.headers[header::WWW_AUTHENTICATE], "Bearer");
    let wrong = h.send(Request::get("/api/audits").header(header::AUTHORIZATION, "Bearer s3cre").body(Body::empty()).unwrap()).await;
    assert_eq!(wrong.status, StatusCode::UNAUTHORIZED);
    let right = h.send(Request::get("/api/audits").header(header::AUTHORIZATION, "Bearer s3cret").body(Body::empty()).unwrap()).await;
    assert_eq!(right.status, StatusCode::OK);
    // The scheme's name is case-insensitive; the token is not.
    for (sent, status) in
        [("bearer s3cret", StatusCode::OK), ("BEARER s3cret", StatusCode::OK), ("bearer S3CRET", StatusCode::UNAUTHORIZED)]
    {
        let reply = h.send(Request::get("/api/audits").header(header::AUTHORIZATION, sent).body(Body::empty()).unwrap()).await;
        assert_eq!(reply.status, status, "{sent}");
    }
    assert_eq!(h.get("/healthz").await.status, StatusCode::OK);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_api_routes_wrong_methods_and_non_multipart_uploads_get_json_errors() {
    let h = harness("api-shapes", |_| {});
    for uri in ["/api/nope", "/api/audits/x/y/z", "/api"] {
        let reply = h.send(Request::delete(uri).body(Body::empty()).unwrap()).await;
        assert_eq!((reply.status, reply.error_code().as_str()), (StatusCode::NOT_FOUND, "not_found"), "{uri}");
    }
    let reply = h.send(Request::post("/healthz").body(Body::empty()).unwrap()).await;
    assert_eq!((reply.status, reply.error_code().as_str()), (StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed"));
    for content_type in [None, Some("application/json")] {
        let mut request = Request::post("/api/audits");
        if let Some(ct) = content_type {
            request = request.header(header::CONTENT_TYPE, ct);
        }
        let reply = h.send(request.body(Body::from("{}")).unwrap()).await;
        assert_eq!((reply.status, reply.error_code().as_str()), (StatusCode::UNSUPPORTED_MEDIA_TYPE, "invalid_multipart"));
        assert!(reply.error_message().contains("send multipart/form-data"));
    }
    assert_eq!(h.uploads_left(), 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cors_is_off_unless_an_origin_is_configured() {
    let preflight = || {
        Request::options("/api/models")
            .header(header::ORIGIN, "https://lab.example")
            .header(header::ACCESS_CONTROL_REQUEST_METHOD, "GET")
            .body(Body::empty())
            .unwrap()
    };
    let off = harness("api-cors-off", |_| {});
    assert!(!off.send(preflight()).await.headers.contains_key(header::ACCESS_CONTROL_ALLOW_ORIGIN));
    let on = harness("api-cors-on", |s| s.cors_origins = vec!["https://lab.example".parse().unwrap()]);
    assert_eq!(on.send(preflight()).await.headers[header::ACCESS_CONTROL_ALLOW_ORIGIN], "https://lab.example");
}

/// `body` in pieces of `piece` bytes with `pause` before each, as a slow
/// link delivers it; with `break_after`, the link breaks after that many pieces.
fn paced(body: &[u8], piece: usize, pause: Duration, break_after: Option<usize>) -> Body {
    let pieces: Vec<axum::body::Bytes> = body.chunks(piece).map(axum::body::Bytes::copy_from_slice).collect();
    let count = break_after.unwrap_or(pieces.len()).min(pieces.len());
    let mut items: Vec<Result<axum::body::Bytes, std::io::Error>> = pieces.into_iter().take(count).map(Ok).collect();
    if break_after.is_some() {
        items.push(Err(std::io::Error::new(std::io::ErrorKind::ConnectionReset, "the link broke")));
    }
    Body::from_stream(futures_util::StreamExt::then(futures_util::stream::iter(items), move |p| async move {
        tokio::time::sleep(pause).await;
        p
    }))
}

/// The frame records of `cadet audit` with `extra` flags on `frames`.
fn cli_records(frames: &Path, out: &Path, extra: &[&str]) -> Vec<Value> {
    crate::audit_planted_with(frames, out, extra);
    std::fs::read_to_string(out.join("audit.jsonl")).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_upload_is_audited_while_it_arrives_and_streams_the_same_records() {
    // A link slow enough that the intake waits between frames: the early
    // ablation stage takes the free job and works while the body arrives.
    let h = harness("api-slow", |s| s.limits.max_frames = 64);
    let (dir, files) = crate::synth_frames("api-slow-frames", 40);
    let pause = Duration::from_millis(3);
    for (params, flags) in [
        (None, vec![]),
        (Some(r#"{"rho_lo": 0.35, "removal": "zero"}"#), vec!["--rho-lo", "0.35", "--removal", "zero"]),
        (Some(r#"{"removal": "prototype"}"#), vec!["--removal", "prototype"]),
    ] {
        // Params after the frames: the stage started with the defaults is void then.
        let mut form = frames_form("planted_head", &files);
        if let Some(p) = params {
            form = form.text("params", p);
        }
        let request = Request::post("/api/audits")
            .header(header::CONTENT_TYPE, form.content_type())
            .body(paced(&form.finish(), 4096, pause, None))
            .unwrap();
        let reply = h.send(request).await;
        assert_eq!(reply.status, StatusCode::ACCEPTED, "{}", reply.text());
        let id = reply.json()["id"].as_str().unwrap().to_string();
        let events = h.stream(&id, None).await;
        let streamed: Vec<Value> = events.iter().filter(|e| e["type"] == "frame").map(|e| e["data"].clone()).collect();
        let expected = cli_records(&dir, &temp_dir("api-slow-cli"), &flags);
        assert_eq!(streamed.len(), files.len());
        assert_eq!(streamed, expected, "params {params:?}");
        assert_eq!(events.last().unwrap()["type"], "summary");
    }
    // Uploads that fail after the early stage took the job: refused, nothing
    // kept, the job and the sessions given back.
    let kept = h.uploads_left();
    let bad_params = frames_form("planted_head", &files).text("params", r#"{"theta": 2}"#);
    let request = Request::post("/api/audits")
        .header(header::CONTENT_TYPE, bad_params.content_type())
        .body(paced(&bad_params.finish(), 4096, pause, None))
        .unwrap();
    let reply = h.send(request).await;
    assert_eq!((reply.status, reply.error_code().as_str()), (StatusCode::BAD_REQUEST, "invalid_params"), "{}", reply.text());
    let form = frames_form("planted_head", &files);
    let request = Request::post("/api/audits")
        .header(header::CONTENT_TYPE, form.content_type())
        .body(paced(&form.finish(), 4096, pause, Some(10)))
        .unwrap();
    let reply = h.send(request).await;
    assert!(reply.status.is_client_error(), "a broken body is refused: {} {}", reply.status, reply.text());
    assert_eq!(h.uploads_left(), kept, "nothing kept of either");
    // The job and the sessions came back (one job here): a fast upload still runs.
    let reply = h.post(frames_form("planted_head", &files[..3])).await;
    assert_eq!(reply.status, StatusCode::ACCEPTED, "{}", reply.text());
    let id = reply.json()["id"].as_str().unwrap().to_string();
    assert_eq!(h.stream(&id, None).await.last().unwrap()["type"], "summary");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn several_model_directories_are_offered_together_and_a_name_is_the_first_directorys() {
    // serve-web.sh's `--models fixtures --models fixtures/highway`, with the first directory given twice.
    let h = harness("api-model-dirs", |s| s.models.extend([repo("fixtures/highway"), repo("fixtures")]));
    let models = h.get("/api/models").await;
    assert_eq!(models.status, StatusCode::OK);
    let names: Vec<String> = models.json().as_array().unwrap().iter().map(|m| m["name"].as_str().unwrap().to_string()).collect();
    let mut expected: Vec<String> = ["boxes_head", "planted_head", "sparsedrive_head"].map(String::from).to_vec();
    for kind in ["confounded", "control"] {
        expected.extend((0..5).map(|seed| format!("{kind}_seed{seed}")));
    }
    expected.sort();
    assert_eq!(names, expected, "every head once");
    let highway = models.json().as_array().unwrap().iter().find(|m| m["name"] == "confounded_seed0").unwrap().clone();
    assert!(highway["inputs"].as_array().unwrap().iter().any(|p| p["name"] == "agent_tokens"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_head_replaced_or_deleted_since_it_was_listed_is_not_used_by_a_new_run() {
    let models = temp_dir("api-swap-models");
    std::fs::create_dir_all(&models).unwrap();
    let head = models.join("h.onnx");
    std::fs::copy(repo("fixtures/planted_head.onnx"), &head).unwrap();
    let dir = models.clone();
    let h = harness("api-swap", move |s| s.models = vec![dir]);
    let bytes = std::fs::read(&planted_frames()[0]).unwrap();
    let form = || Multipart::new().text("model", "h").file("frames", "f.safetensors", &bytes);
    let first = h.post(form()).await;
    assert!(first.status.is_success(), "{}", first.text());
    // Replaced by a head outside the contract: the cached one must not audit the next run.
    std::fs::copy(repo("fixtures/no_mask_head.onnx"), &head).unwrap();
    let replaced = h.post(form()).await;
    assert_eq!((replaced.status, replaced.error_code().as_str()), (StatusCode::BAD_REQUEST, "unknown_model"));
    std::fs::remove_file(&head).unwrap();
    let deleted = h.post(form()).await;
    assert_eq!((deleted.status, deleted.error_code().as_str()), (StatusCode::BAD_REQUEST, "unknown_model"));
    assert!(deleted.error_message().contains("no model `h`"), "{}", deleted.text());
}
