//! The server as an attacker tries it, through the real `cadet serve` on
//! loopback: fields that swap the head after the checks, resume ids that
//! overflow, errors that are not the API's JSON, DELETE racing the end of a
//! run, slow clients holding every queue place or connection, and rejected
//! uploads logged as internal errors.

#![allow(clippy::disallowed_methods)] // these tests wait on a real server with deadlines

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::server::{Server, agent, form, start, start_logged};
use crate::{Multipart, planted_frames, temp_dir};

/// A raw HTTP/1.1 exchange: `request` as bytes, the status and body back.
fn raw(server: &Server, request: &[u8]) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", server.port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    s.write_all(request).unwrap();
    let mut response = Vec::new();
    let _ = s.read_to_end(&mut response);
    let response = String::from_utf8_lossy(&response).into_owned();
    let status = response.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    (status, response.split_once("\r\n\r\n").map_or(String::new(), |(_, b)| b.to_string()))
}

/// As [`raw`], sending on whatever the server does meanwhile (status 0: no answer).
fn raw_lenient(server: &Server, request: &[u8]) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", server.port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    for piece in request.chunks(64 << 10) {
        if s.write_all(piece).is_err() {
            break;
        }
    }
    let mut response = Vec::new();
    let _ = s.read_to_end(&mut response);
    let response = String::from_utf8_lossy(&response).into_owned();
    let status = response.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    (status, response.split_once("\r\n\r\n").map_or(String::new(), |(_, b)| b.to_string()))
}

/// The API's error shape, and its code.
fn error_code(body: &str) -> String {
    let v: Value = serde_json::from_str(body).unwrap_or_else(|e| panic!("not JSON ({e}): {body:?}"));
    assert!(v["error"]["message"].as_str().is_some_and(|m| !m.is_empty()), "{body}");
    v["error"]["code"].as_str().unwrap_or_else(|| panic!("no code: {body}")).to_string()
}

fn delete(server: &Server, id: &str) -> u16 {
    agent().delete(server.url(&format!("/api/audits/{id}"))).call().map_or(0, |r| r.status().as_u16())
}

#[test]
fn a_field_that_comes_twice_is_refused_by_name() {
    let data = temp_dir("hard-twice");
    let server = start(&data, &[]);
    let frame = std::fs::read(&planted_frames()[0]).unwrap();
    let swap = Multipart::new().text("model", "planted_head").file("frames", "f.safetensors", &frame).text("model", "sparsedrive_head");
    let (status, body) = server.post(swap);
    assert_eq!((status, body["error"]["code"].as_str()), (400, Some("invalid_field")), "{body}");
    assert!(body["error"]["message"].as_str().unwrap().contains("`model`"), "{body}");
    let twice = Multipart::new().text("model", "planted_head").text("params", "{}").text("params", r#"{"theta": 0.1}"#);
    let (status, body) = server.post(twice.file("frames", "f.safetensors", &frame));
    assert_eq!(status, 400, "{body}");
    assert!(body["error"]["message"].as_str().unwrap().contains("`params`"), "{body}");
    assert_eq!(server.json("/api/audits"), serde_json::json!([]), "nothing stored");
    assert_eq!(std::fs::read_dir(data.join("uploads")).unwrap().count(), 0);
    drop(server);
    std::fs::remove_dir_all(&data).ok();
}

#[test]
fn resume_ids_out_of_range_and_malformed_requests_get_json_errors() {
    let data = temp_dir("hard-ids");
    let server = start(&data, &[]);
    let (status, reply) = server.post(form("planted_head", &planted_frames()));
    assert_eq!(status, 202);
    let id = reply["id"].as_str().unwrap().to_string();
    let events = server.stream(&id, 0);
    let last = events.last().unwrap()["id"].as_u64().unwrap();
    assert_eq!(server.stream(&id, last), Vec::<Value>::new(), "nothing after the last event");

    let get = |path: &str, header: Option<&str>| {
        let request = format!("GET {path} HTTP/1.1\r\nHost: x\r\n{}Connection: close\r\n\r\n", header.unwrap_or(""));
        raw(&server, request.as_bytes())
    };
    let events_path = format!("/api/audits/{id}/events");
    for (path, header, status, code) in [
        (format!("{events_path}?after=9223372036854775808"), None, 400, "invalid_last_event_id"),
        (format!("{events_path}?after=-1"), None, 400, "invalid_last_event_id"),
        (format!("{events_path}?after=abc"), None, 400, "invalid_last_event_id"),
        (format!("{events_path}?after=+5"), None, 400, "invalid_last_event_id"),
        (events_path.clone(), Some("Last-Event-ID: 18446744073709551615\r\n"), 400, "invalid_last_event_id"),
        (events_path.clone(), Some("Last-Event-ID: two\r\n"), 400, "invalid_last_event_id"),
        (String::from("/api/audits/%ff%fe"), None, 400, "bad_request"),
        (String::from("/api/audits/%ff%fe/events"), None, 400, "bad_request"),
        (String::from("/api/no/such/route"), None, 404, "not_found"),
    ] {
        let (got, body) = get(&path, header);
        assert_eq!((got, error_code(&body).as_str()), (status, code), "{path} {header:?}: {body}");
        if code == "invalid_last_event_id" && path.contains("922") {
            assert!(body.contains("out of range"), "{body}");
        }
    }
    // Heads hyper itself refuses, before any route runs.
    let long_path = format!("/api/audits/{}", "a".repeat(70_000));
    // Over the API's 64 KiB head limit, under hyper's read buffer (128 KiB),
    // so the whole head is read and the answer does not race the client's
    // write (hyper's own 431 is rewritten the way listen's unit test shows).
    let huge_header = format!("X-Big: {}\r\n", "b".repeat(120_000));
    let big_header = format!("X-Big: {}\r\n", "b".repeat(66_000));
    for (request, status, code) in [
        (format!("GET {long_path} HTTP/1.1\r\nHost: x\r\n\r\n"), 414, "uri_too_long"),
        (String::from("POST /api/audits HTTP/1.1\r\nHost: x\r\nContent-Length: -5\r\n\r\n"), 400, "bad_request"),
        (String::from("GET /api/models HTTP/1.1\r\nHost: x\r\nBad Header\r\n\r\n"), 400, "bad_request"),
        (format!("GET /api/models HTTP/1.1\r\nHost: x\r\nConnection: close\r\n{huge_header}\r\n"), 431, "headers_too_large"),
        (format!("GET /api/models HTTP/1.1\r\nHost: x\r\nConnection: close\r\n{big_header}\r\n"), 431, "headers_too_large"),
    ] {
        let (got, body) = raw(&server, request.as_bytes());
        assert_eq!(got, status, "{:?}: {body}", &request[..40]);
        assert_eq!(error_code(&body), code, "{:?}", &request[..40]);
    }
    // The largest id the store can hold is a valid (empty) resume point.
    let (status, body) = get(&format!("{events_path}?after=9223372036854775807"), Some("Accept: application/x-ndjson\r\n"));
    assert_eq!((status, body.trim()), (200, "0"), "an empty chunked stream: {body:?}");
    drop(server);
    std::fs::remove_dir_all(&data).ok();
}

#[test]
fn a_rejected_upload_is_not_logged_as_an_internal_error() {
    let data = temp_dir("hard-log");
    let log = temp_dir("hard-log-file");
    let server = start_logged(&data, &[], Some(&log));
    let truncated = std::fs::read(crate::repo("fixtures/malformed/truncated.safetensors")).unwrap();
    // The bad frame first, then 24 MiB more: the intake stops on the first
    // while the rest is still on its way.
    let mut bad = Multipart::new().text("model", "planted_head").file("frames", "bad.safetensors", &truncated);
    for k in 0..24 {
        bad = bad.file("frames", &format!("more_{k}.safetensors"), &vec![0_u8; 1 << 20]);
    }
    let content_type = bad.content_type();
    let body = bad.finish();
    let mut request = format!(
        "POST /api/audits HTTP/1.1\r\nHost: x\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    )
    .into_bytes();
    request.extend(body);
    let (status, reply) = raw_lenient(&server, &request);
    assert_eq!(server.get("/healthz").0, 200);
    drop(server);
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(!text.contains("internal error"), "a client's bad frame is not an internal error:\n{text}");
    // The server read the rest of the body, so the client, still sending, got its answer.
    assert_eq!((status, error_code(&reply).as_str()), (400, "invalid_frame"), "{reply}");
    std::fs::remove_file(&log).ok();
    std::fs::remove_dir_all(&data).ok();
}

#[test]
fn deleting_runs_as_they_end_leaves_nothing_behind() {
    let data = temp_dir("hard-delete");
    let log = temp_dir("hard-delete-log");
    let server = start_logged(&data, &["--jobs", "2", "--queue", "16"], Some(&log));
    let files = planted_frames();
    // Delays from 0 to 20 ms after the upload: before, during and after the run ends.
    for k in 0..42_u64 {
        let (status, reply) = server.post(form("planted_head", &files));
        assert_eq!(status, 202, "{reply}");
        let id = reply["id"].as_str().unwrap().to_string();
        std::thread::sleep(Duration::from_millis(k % 21));
        assert_eq!(delete(&server, &id), 204, "run {k} ({id})");
        assert_eq!(server.get(&format!("/api/audits/{id}")).0, 404);
    }
    assert_eq!(server.json("/api/audits"), serde_json::json!([]));
    for dir in ["runs", "uploads"] {
        let left: Vec<_> = std::fs::read_dir(data.join(dir)).map(|d| d.flatten().map(|e| e.file_name()).collect()).unwrap_or_default();
        assert!(left.is_empty(), "{dir}/ still holds {left:?}");
    }
    drop(server);
    let text = std::fs::read_to_string(&log).unwrap();
    for bad in ["internal error", "FOREIGN KEY", "storing the summary", "Directory not empty"] {
        assert!(!text.contains(bad), "the log says `{bad}`:\n{text}");
    }
    std::fs::remove_file(&log).ok();
    std::fs::remove_dir_all(&data).ok();
}

/// Opens an upload that declares `length` bytes and sends one byte a second.
pub(crate) fn trickle(port: u16, length: usize) -> std::thread::JoinHandle<(u16, String)> {
    std::thread::spawn(move || {
        let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
        s.set_read_timeout(Some(Duration::from_millis(900))).unwrap();
        let head = format!(
            "POST /api/audits HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=b\r\nContent-Length: {length}\r\n\r\n\
             --b\r\nContent-Disposition: form-data; name=\"model\"\r\n\r\nplanted_head\r\n\
             --b\r\nContent-Disposition: form-data; name=\"frames\"; filename=\"f.safetensors\"\r\n\r\n"
        );
        s.write_all(head.as_bytes()).unwrap();
        let mut response = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(60);
        while Instant::now() < deadline {
            if s.write_all(b"C").is_err() {
                break;
            }
            let mut buf = [0_u8; 4096];
            match s.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => response.extend_from_slice(&buf[..n]),
                Err(_) if !response.is_empty() => break,
                Err(_) => {}
            }
        }
        let response = String::from_utf8_lossy(&response).into_owned();
        let status = response.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
        (status, response.split_once("\r\n\r\n").map_or(String::new(), |(_, b)| b.to_string()))
    })
}

#[test]
fn slow_uploads_give_their_queue_place_back_and_a_fast_one_gets_through() {
    let data = temp_dir("hard-slow");
    let server = start(&data, &["--jobs", "1", "--queue", "1"]);
    // Every place taken by a client that sends a byte a second.
    let slow: Vec<_> = (0..2).map(|_| trickle(server.port, 1 << 20)).collect();
    std::thread::sleep(Duration::from_millis(500));
    let (status, body) = server.post(form("planted_head", &planted_frames()));
    assert_eq!(status, 503, "both places are held: {body}");
    let started = Instant::now();
    let accepted = loop {
        let (status, reply) = server.post(form("planted_head", &planted_frames()));
        if status == 202 {
            break reply;
        }
        assert_eq!(status, 503, "{reply}");
        assert!(started.elapsed() < Duration::from_secs(30), "the slow uploads still hold the queue after 30 s");
        std::thread::sleep(Duration::from_millis(250));
    };
    eprintln!("a fast upload got through {:.1} s after two slow ones took every place", started.elapsed().as_secs_f64());
    for client in slow {
        let (status, body) = client.join().unwrap();
        assert_eq!((status, error_code(&body).as_str()), (408, "timeout"), "{body}");
        assert!(body.contains("KiB/s"), "{body}");
    }
    let events = server.stream(accepted["id"].as_str().unwrap(), 0);
    assert_eq!(events.last().unwrap()["type"], "summary");
    drop(server);
    std::fs::remove_dir_all(&data).ok();
}

#[test]
fn connections_that_never_finish_their_headers_are_closed() {
    let data = temp_dir("hard-headers");
    let server = start(&data, &["--header-timeout-s", "2"]);
    let mut open: Vec<TcpStream> = (0..100)
        .map(|_| {
            let mut s = TcpStream::connect(("127.0.0.1", server.port)).unwrap();
            s.write_all(b"GET /api/models HTTP/1.1\r\nHost: x\r\nX-Slow: ").unwrap();
            s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
            s
        })
        .collect();
    let started = Instant::now();
    for s in &mut open {
        let mut buf = Vec::new();
        // The server closes the connection (EOF, possibly after a 408).
        let _ = s.read_to_end(&mut buf);
    }
    let waited = started.elapsed();
    assert!(waited < Duration::from_secs(8), "unfinished headers held connections for {waited:?}");
    assert_eq!(server.get("/healthz").0, 200, "still serving");
    drop(server);
    std::fs::remove_dir_all(&data).ok();
}
