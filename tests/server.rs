//! The audit server as a black box: the real `cadet serve` binary on
//! loopback, driven over HTTP by several clients at once, fed malformed
//! uploads, killed with SIGKILL mid-run and restarted.

#![allow(clippy::disallowed_methods)] // these tests wait on a real server with deadlines

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::{Multipart, audit_planted, planted_frames, repo, synth_frames, temp_dir};

pub(crate) struct Server {
    child: Child,
    pub(crate) port: u16,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub(crate) fn start(data: &Path, extra: &[&str]) -> Server {
    start_logged(data, extra, None)
}

/// As [`start`], the server's log written to `log` when given.
pub(crate) fn start_logged(data: &Path, extra: &[&str], log: Option<&Path>) -> Server {
    let port = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let stderr = log.map_or_else(Stdio::null, |path| Stdio::from(std::fs::File::create(path).unwrap()));
    let child = Command::new(env!("CARGO_BIN_EXE_cadet"))
        .args(["serve", "--addr", &format!("127.0.0.1:{port}"), "--models"])
        .arg(repo("fixtures"))
        .arg("--data")
        .arg(data)
        .args(extra)
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .unwrap();
    let server = Server { child, port };
    let deadline = Instant::now() + Duration::from_secs(20);
    while server.get("/healthz").0 != 200 {
        assert!(Instant::now() < deadline, "server did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
    server
}

pub(crate) fn agent() -> ureq::Agent {
    ureq::Agent::config_builder().http_status_as_error(false).timeout_global(Some(Duration::from_secs(120))).build().into()
}

impl Server {
    pub(crate) fn url(&self, path: &str) -> String {
        format!("http://127.0.0.1:{}{path}", self.port)
    }
    pub(crate) fn get(&self, path: &str) -> (u16, String) {
        match agent().get(self.url(path)).call() {
            Ok(mut r) => (r.status().as_u16(), r.body_mut().read_to_string().unwrap_or_default()),
            Err(_) => (0, String::new()),
        }
    }
    pub(crate) fn json(&self, path: &str) -> Value {
        let (status, body) = self.get(path);
        assert_eq!(status, 200, "{path}: {body}");
        serde_json::from_str(&body).unwrap()
    }
    pub(crate) fn post(&self, form: Multipart) -> (u16, Value) {
        let ct = form.content_type();
        let mut r = agent().post(self.url("/api/audits")).header("Content-Type", ct).send(&form.finish()[..]).unwrap();
        let body = r.body_mut().read_to_string().unwrap();
        (r.status().as_u16(), serde_json::from_str(&body).unwrap_or(Value::Null))
    }
    /// The NDJSON stream after event `after`, read to its end.
    pub(crate) fn stream(&self, id: &str, after: u64) -> Vec<Value> {
        let r = agent()
            .get(self.url(&format!("/api/audits/{id}/events?after={after}")))
            .header("Accept", "application/x-ndjson")
            .call()
            .unwrap();
        assert_eq!(r.status().as_u16(), 200);
        BufReader::new(r.into_body().into_reader()).lines().map(|l| serde_json::from_str(&l.unwrap()).unwrap()).collect()
    }
}

pub(crate) fn form(model: &str, files: &[PathBuf]) -> Multipart {
    let mut form = Multipart::new().text("model", model);
    for f in files {
        form = form.file("frames", f.file_name().unwrap().to_str().unwrap(), &std::fs::read(f).unwrap());
    }
    form
}

fn frame_records(events: &[Value]) -> Vec<Value> {
    events.iter().filter(|e| e["type"] == "frame").map(|e| e["data"].clone()).collect()
}

/// `cadet audit` on the same frames: the records every stream must carry.
fn reference(frames: &Path, name: &str) -> Vec<Value> {
    let out = temp_dir(name);
    audit_planted(frames, &out);
    let text = std::fs::read_to_string(out.join("audit.jsonl")).unwrap();
    std::fs::remove_dir_all(&out).ok();
    text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

#[test]
fn several_clients_at_once_each_get_their_whole_stream() {
    let data = temp_dir("server-clients");
    let server = start(&data, &["--workers", "1", "--jobs", "1", "--queue", "8"]);
    let expected = reference(&repo("fixtures/frames/planted"), "server-clients-ref");
    let files = planted_frames();
    let (tx, rx) = mpsc::channel();
    std::thread::scope(|scope| {
        for client in 0..4 {
            let (tx, files, server) = (tx.clone(), &files, &server);
            scope.spawn(move || {
                let (status, reply) = server.post(form("planted_head", files));
                assert_eq!(status, 202, "client {client}: {reply}");
                let id = reply["id"].as_str().unwrap().to_string();
                tx.send((client, id.clone(), server.stream(&id, 0))).unwrap();
            });
        }
        drop(tx);
        let deadline = Instant::now() + Duration::from_secs(120);
        let mut seen = 0;
        while seen < 4 {
            let left = deadline.saturating_duration_since(Instant::now());
            let (client, id, events) = rx.recv_timeout(left).expect("every client's stream ends within 120 s");
            assert_eq!(frame_records(&events), expected, "client {client}: the stream carries cadet audit's records");
            assert_eq!(events.last().unwrap()["type"], "summary", "client {client}");
            let ids: Vec<u64> = events.iter().map(|e| e["id"].as_u64().unwrap()).collect();
            assert_eq!(ids, (1..=ids.len() as u64).collect::<Vec<_>>(), "client {client}: no gap, no repeat");
            assert_eq!(server.json(&format!("/api/audits/{id}"))["status"], "done");
            seen += 1;
        }
    });
    assert_eq!(server.json("/api/audits").as_array().unwrap().len(), 4);
    drop(server);
    std::fs::remove_dir_all(&data).ok();
}

/// Sends request headers declaring `length` body bytes, and no body.
fn declare_body(port: u16, length: usize) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(
        s,
        "POST /api/audits HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=b\r\nContent-Length: {length}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut response = String::new();
    let _ = s.read_to_string(&mut response);
    let status = response.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    (status, response.split_once("\r\n\r\n").map_or(String::new(), |(_, b)| b.to_string()))
}

#[test]
fn malformed_uploads_get_4xx_and_the_server_keeps_serving() {
    let data = temp_dir("server-malformed");
    let server = start(&data, &["--max-upload-mb", "1"]);
    let bytes = std::fs::read(&planted_frames()[0]).unwrap();
    let malformed = |name: &str| std::fs::read(repo("fixtures/malformed").join(name)).unwrap();
    let cases = [
        (
            "truncated",
            Multipart::new().text("model", "planted_head").file("frames", "t.safetensors", &malformed("truncated.safetensors")),
            400,
            "invalid_frame",
        ),
        (
            "lying header",
            Multipart::new().text("model", "planted_head").file("frames", "l.safetensors", &malformed("lying_header.safetensors")),
            400,
            "invalid_frame",
        ),
        (
            "wrong shape",
            Multipart::new().text("model", "planted_head").file("frames", "w.safetensors", &malformed("wrong_shape.safetensors")),
            400,
            "invalid_frame",
        ),
        ("unknown model", Multipart::new().text("model", "nope").file("frames", "f.safetensors", &bytes), 400, "unknown_model"),
        (
            "traversal",
            Multipart::new().text("model", "../../etc/passwd").file("frames", "f.safetensors", &bytes),
            400,
            "invalid_model_name",
        ),
        (
            "traversal in the file name",
            Multipart::new().text("model", "planted_head").file(
                "frames",
                "../../../tmp/x.safetensors",
                &malformed("truncated.safetensors"),
            ),
            400,
            "invalid_frame",
        ),
    ];
    for (what, form, status, code) in cases {
        let (got, body) = server.post(form);
        assert_eq!(got, status, "{what}: {body}");
        assert_eq!(body["error"]["code"], code, "{what}");
        assert!(body["error"]["message"].as_str().is_some_and(|m| m.len() > 10), "{what}: a clear message");
    }
    let (status, body) = declare_body(server.port, 2 << 20);
    assert_eq!(status, 413, "a body declared over --max-upload-mb: {body}");
    assert!(body.contains("payload_too_large"));
    // Still serving, and nothing of the above was kept.
    assert_eq!(server.get("/healthz").0, 200);
    assert_eq!(server.json("/api/audits"), serde_json::json!([]));
    assert_eq!(std::fs::read_dir(data.join("uploads")).unwrap().count(), 0);
    let (status, reply) = server.post(form("planted_head", &planted_frames()));
    assert_eq!(status, 202);
    let events = server.stream(reply["id"].as_str().unwrap(), 0);
    assert_eq!(events.last().unwrap()["type"], "summary");
    drop(server);
    std::fs::remove_dir_all(&data).ok();
}

/// Reads the stream until the first frame event, then kills the server.
fn kill_at_first_frame(server: &mut Server, id: &str) -> Vec<Value> {
    let r = agent().get(server.url(&format!("/api/audits/{id}/events"))).header("Accept", "application/x-ndjson").call().unwrap();
    let mut seen = Vec::new();
    for line in BufReader::new(r.into_body().into_reader()).lines() {
        let event: Value = serde_json::from_str(&line.unwrap()).unwrap();
        let is_frame = event["type"] == "frame";
        seen.push(event);
        if is_frame {
            break;
        }
    }
    server.child.kill().unwrap(); // SIGKILL: no shutdown path runs
    server.child.wait().unwrap();
    seen
}

#[test]
fn a_server_killed_mid_run_keeps_finished_runs_and_resumes_the_interrupted_one() {
    let data = temp_dir("server-restart");
    let (frames_dir, files) = synth_frames("server-restart-frames", 3000);
    let mut server = start(&data, &["--workers", "1"]);
    let (_, small) = server.post(form("planted_head", &planted_frames()));
    let small_id = small["id"].as_str().unwrap().to_string();
    let small_events = server.stream(&small_id, 0);
    let (status, big) = server.post(form("planted_head", &files));
    assert_eq!(status, 202, "{big}");
    let big_id = big["id"].as_str().unwrap().to_string();
    let before = kill_at_first_frame(&mut server, &big_id);
    assert_eq!(before.last().unwrap()["type"], "frame");

    let server = start(&data, &["--workers", "2"]);
    let small_run = server.json(&format!("/api/audits/{small_id}"));
    assert_eq!(small_run["status"], "done", "a finished run is intact");
    assert_eq!(server.stream(&small_id, 0), small_events, "its stream is what it was");
    let big_run = server.json(&format!("/api/audits/{big_id}"));
    assert_eq!(big_run["status"], "interrupted");
    assert_eq!(big_run["frames"], files.len(), "the uploads are kept");
    let stored = server.stream(&big_id, 0);
    assert_eq!(&stored[..before.len()], &before[..], "every event a client saw was stored");
    let notice = stored.last().unwrap();
    assert_eq!((notice["type"].as_str(), notice["data"]["code"].as_str()), (Some("error"), Some("interrupted")));
    assert!(notice.get("id").is_none(), "the notice is not part of the stored stream");

    // Resume, eight clients at once: one starts the run, the others are
    // told it is no longer interrupted (two copies of one run used to race).
    let resume_url = server.url(&format!("/api/audits/{big_id}/resume"));
    let statuses: Vec<u16> = std::thread::scope(|scope| {
        let clients: Vec<_> = (0..8).map(|_| scope.spawn(|| agent().post(&resume_url).send_empty().unwrap().status().as_u16())).collect();
        clients.into_iter().map(|c| c.join().unwrap()).collect()
    });
    assert_eq!(statuses.iter().filter(|&&s| s == 202).count(), 1, "{statuses:?}");
    assert!(statuses.iter().all(|&s| s == 202 || s == 409), "{statuses:?}");
    // And continue the stream from the last event seen before the kill.
    let last_seen = before.last().unwrap()["id"].as_u64().unwrap();
    let rest = server.stream(&big_id, last_seen);
    assert_eq!(rest.first().unwrap()["id"].as_u64(), Some(last_seen + 1), "continues where the client left");
    assert_eq!(rest.last().unwrap()["type"], "summary");
    let whole: Vec<Value> = before.iter().chain(&rest).cloned().collect();
    let ids: Vec<u64> = whole.iter().map(|e| e["id"].as_u64().unwrap()).collect();
    assert_eq!(ids, (1..=ids.len() as u64).collect::<Vec<_>>(), "no gap, no repeat across the kill");
    assert_eq!(frame_records(&whole), reference(&frames_dir, "server-restart-ref"), "the resumed run equals cadet audit");
    assert_eq!(server.json(&format!("/api/audits/{big_id}"))["status"], "done");
    drop(server);
    std::fs::remove_dir_all(&data).ok();
    std::fs::remove_dir_all(&frames_dir).ok();
}

#[test]
fn a_resume_whose_stored_upload_was_damaged_fails_and_keeps_the_stream_it_had() {
    let data = temp_dir("server-damaged");
    let (frames_dir, files) = synth_frames("server-damaged-frames", 3000);
    let mut server = start(&data, &["--workers", "1"]);
    let (status, run) = server.post(form("planted_head", &files));
    assert_eq!(status, 202, "{run}");
    let id = run["id"].as_str().unwrap().to_string();
    let before = kill_at_first_frame(&mut server, &id);
    // The second half of the stored upload lost (a disk fault, a hand in
    // the data folder): computed again, the run's events are not the ones
    // its clients saw, and a resume used to finish `done` with both mixed.
    let pack = data.join("uploads").join(&id).join("frames.pack");
    let bytes = std::fs::metadata(&pack).unwrap().len();
    std::fs::OpenOptions::new().write(true).open(&pack).unwrap().set_len(bytes / 2).unwrap();
    let server = start(&data, &["--workers", "1"]);
    let resumed = agent().post(server.url(&format!("/api/audits/{id}/resume"))).send_empty().unwrap();
    assert_eq!(resumed.status().as_u16(), 202);
    let stream = server.stream(&id, 0);
    assert_eq!(&stream[..before.len()], &before[..], "the stream a client saw is kept");
    let last = stream.last().unwrap();
    assert_eq!((last["type"].as_str(), last["data"]["code"].as_str()), (Some("error"), Some("audit_failed")), "{last}");
    assert!(last["data"]["message"].as_str().unwrap().contains("its upload on the server was changed or damaged"), "{last}");
    let ids: Vec<u64> = stream.iter().map(|e| e["id"].as_u64().unwrap()).collect();
    assert_eq!(ids, (1..=ids.len() as u64).collect::<Vec<_>>(), "no repeat: the failure comes after every stored event");
    assert_eq!(server.json(&format!("/api/audits/{id}"))["status"], "failed");
    drop(server);
    std::fs::remove_dir_all(&data).ok();
    std::fs::remove_dir_all(&frames_dir).ok();
}

#[test]
fn a_resume_after_the_head_file_changed_is_refused_and_keeps_the_run() {
    let data = temp_dir("server-swap");
    let models = temp_dir("server-swap-models");
    std::fs::create_dir_all(&models).unwrap();
    let head = models.join("swap_head.onnx");
    std::fs::copy(repo("fixtures/planted_head.onnx"), &head).unwrap();
    let (frames_dir, files) = synth_frames("server-swap-frames", 3000);
    let models_arg = models.to_str().unwrap();
    let mut server = start(&data, &["--workers", "1", "--models", models_arg]);
    let (status, run) = server.post(form("swap_head", &files));
    assert_eq!(status, 202, "{run}");
    let id = run["id"].as_str().unwrap().to_string();
    kill_at_first_frame(&mut server, &id);

    // Another head under the same name: its plans would finish the run
    // under the first one's records.
    std::fs::copy(repo("fixtures/boxes_head.onnx"), &head).unwrap();
    let server = start(&data, &["--models", models_arg]);
    let mut refused = agent().post(server.url(&format!("/api/audits/{id}/resume"))).send_empty().unwrap();
    let body: Value = serde_json::from_str(&refused.body_mut().read_to_string().unwrap()).unwrap();
    assert_eq!((refused.status().as_u16(), body["error"]["code"].as_str()), (409, Some("model_changed")), "{body}");
    assert!(body["error"]["message"].as_str().unwrap().contains("has changed since run"), "{body}");
    assert_eq!(server.json(&format!("/api/audits/{id}"))["status"], "interrupted", "the run is kept as it was");

    // The head it began with again: it resumes and finishes.
    std::fs::copy(repo("fixtures/planted_head.onnx"), &head).unwrap();
    let resumed = agent().post(server.url(&format!("/api/audits/{id}/resume"))).send_empty().unwrap();
    assert_eq!(resumed.status().as_u16(), 202);
    assert_eq!(server.stream(&id, 0).last().unwrap()["type"], "summary");
    drop(server);
    for d in [&data, &models, &frames_dir] {
        std::fs::remove_dir_all(d).ok();
    }
}

#[test]
fn sigterm_during_an_upload_refuses_it_and_stops_at_once() {
    let data = temp_dir("server-sigterm-upload");
    // No minimum rate: only the shutdown can end this upload early.
    let mut server = start(&data, &["--min-upload-kib-per-s", "0", "--shutdown-grace-s", "20"]);
    let upload = crate::hardening::trickle(server.port, 1 << 20);
    std::thread::sleep(Duration::from_millis(1500));
    let asked = Instant::now();
    assert!(Command::new("kill").args(["-TERM", &server.child.id().to_string()]).status().unwrap().success());
    let (status, body) = upload.join().unwrap();
    let code: Value = serde_json::from_str(&body).unwrap_or(Value::Null);
    assert_eq!((status, code["error"]["code"].as_str()), (503, Some("busy")), "{body}");
    assert!(body.contains("shutting down"), "{body}");
    let deadline = Instant::now() + Duration::from_secs(15);
    while server.child.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "the upload held the shutdown");
        std::thread::sleep(Duration::from_millis(20));
    }
    eprintln!("stopped {:.1} s after SIGTERM with an upload arriving", asked.elapsed().as_secs_f64());
    let server = start(&data, &[]);
    assert_eq!(server.json("/api/audits"), serde_json::json!([]), "nothing of the upload was stored");
    drop(server);
    std::fs::remove_dir_all(&data).ok();
}

#[test]
fn sigterm_mid_run_stops_cleanly_and_marks_the_run_interrupted() {
    let data = temp_dir("server-sigterm");
    let (frames_dir, files) = synth_frames("server-sigterm-frames", 3000);
    let log = temp_dir("server-sigterm-log");
    std::fs::create_dir_all(&log).unwrap();
    let mut server = start_logged(&data, &["--workers", "1", "--jobs", "1", "--shutdown-grace-s", "0"], Some(&log.join("stderr")));
    let (_, big) = server.post(form("planted_head", &files));
    let id = big["id"].as_str().unwrap().to_string();
    // A second run waits in the queue behind it (one job).
    let (status, queued) = server.post(form("planted_head", &planted_frames()));
    assert_eq!(status, 202, "{queued}");
    let queued_id = queued["id"].as_str().unwrap().to_string();
    // Wait until it runs, then ask the server to stop.
    let deadline = Instant::now() + Duration::from_secs(30);
    while server.json(&format!("/api/audits/{id}"))["events"].as_u64().unwrap_or(0) < 2 {
        assert!(Instant::now() < deadline, "the run did not start");
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(Command::new("kill").args(["-TERM", &server.child.id().to_string()]).status().unwrap().success());
    let deadline = Instant::now() + Duration::from_secs(30);
    let status = loop {
        if let Some(s) = server.child.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < deadline, "server did not stop on SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "{status}");
    let said = std::fs::read_to_string(log.join("stderr")).unwrap();
    assert!(said.contains("cadet serve: 2 audit(s) interrupted (running or queued)"), "the queued one is counted too: {said}");
    let server = start(&data, &[]);
    for run_id in [&id, &queued_id] {
        let run = server.json(&format!("/api/audits/{run_id}"));
        assert_eq!(run["status"], "interrupted", "{run}");
    }
    drop(server);
    for d in [&data, &frames_dir, &log] {
        std::fs::remove_dir_all(d).ok();
    }
}
