//! `cadet serve`: static workbench, health, errors, shutdown, binding rules.

#![allow(clippy::disallowed_methods)] // tests wait on a real server with deadlines; the core's no-clock rule is not theirs

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::{cadet, stderr, temp_dir};

/// A free loopback port (bound, then released for the server).
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A minimal HTTP/1.1 GET on loopback: (status, body).
pub fn get(port: u16, path: &str) -> (u16, String) {
    let mut stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(stream, "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n").unwrap();
    let mut response = String::new();
    stream.read_to_string(&mut response).unwrap();
    let status = response.split_whitespace().nth(1).and_then(|s| s.parse().ok()).unwrap_or(0);
    let body = response.split_once("\r\n\r\n").map_or(String::new(), |(_, b)| b.to_string());
    (status, body)
}

struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn start(port: u16, static_dir: &std::path::Path) -> Server {
    let child = Command::new(env!("CARGO_BIN_EXE_cadet"))
        .args(["serve", "--addr", &format!("127.0.0.1:{port}"), "--static-dir", static_dir.to_str().unwrap(), "--data"])
        .arg(static_dir.join("data"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "server did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
    Server(child)
}

#[test]
fn serves_the_workbench_health_and_json_errors_then_stops_on_sigterm() {
    let dir = temp_dir("serve");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("index.html"), "<!doctype html><title>CADET</title>").unwrap();
    let port = free_port();
    let mut server = start(port, &dir);
    assert_eq!(get(port, "/healthz"), (200, "ok".to_string()));
    let (status, body) = get(port, "/");
    assert_eq!(status, 200);
    assert!(body.contains("<title>CADET</title>"));
    let (status, body) = get(port, "/no/such/page");
    assert_eq!(status, 404);
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(v["error"]["code"], "not_found");
    // The workbench is here: the miss is not called a missing build.
    assert_eq!(v["error"]["message"], "no such page (the workbench is at /, the audit API under /api)");
    std::fs::remove_file(dir.join("index.html")).unwrap();
    let (_, body) = get(port, "/no/such/page");
    assert!(body.contains("it is not built yet: run `scripts/setup-web.sh`"), "{body}");
    let (status, _) = get(port, "/../../etc/passwd");
    assert!(status == 404 || status == 400, "traversal must not escape the static dir ({status})");
    // Graceful shutdown on SIGTERM.
    let pid = server.0.id().to_string();
    assert!(Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if let Some(status) = server.0.try_wait().unwrap() {
            assert!(status.success(), "exit after SIGTERM: {status}");
            break;
        }
        assert!(Instant::now() < deadline, "server did not stop on SIGTERM");
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut err = String::new();
    server.0.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    assert!(err.contains(&format!("http://127.0.0.1:{port}/")), "prints the address: {err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn binding_beyond_loopback_needs_a_token() {
    let out = cadet(&["serve", "--addr", "0.0.0.0:0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--token"));
    // A token no client can send (HTTP trims header values) is refused, not taken.
    for token in [" ", "secret\n", " secret"] {
        let out = cadet(&["serve", "--addr", "0.0.0.0:0", "--token", token]);
        assert_eq!(out.status.code(), Some(2), "{token:?}");
        assert!(stderr(&out).contains("begins or ends with white space"), "{token:?}: {}", stderr(&out));
    }
}

#[test]
fn a_zero_worker_or_job_count_names_its_flag() {
    for (flag, needle) in [("--jobs", "--jobs must be at least 1"), ("--workers", "--workers must be at least 1")] {
        let out = cadet(&["serve", "--addr", "127.0.0.1:0", flag, "0"]);
        assert_eq!(out.status.code(), Some(2), "{flag}");
        assert!(stderr(&out).contains(needle), "{flag}: {}", stderr(&out));
    }
}

#[test]
fn every_zero_flag_is_named_in_one_message() {
    let out = cadet(&["serve", "--addr", "127.0.0.1:0", "--max-frames", "0", "--jobs", "0", "--header-timeout-s", "0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--max-frames, --header-timeout-s, --jobs must each be at least 1, got 0"), "{}", stderr(&out));
}
