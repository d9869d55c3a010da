//! End-to-end tests that drive the built `cadet` binary (one test binary,
//! one module per command).

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test that cannot set up should fail loudly

mod api;
mod audit;
mod auditor;
mod bench;
mod frames;
mod fuzz;
mod hardening;
mod serve;
mod server;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn cadet(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cadet")).args(args).output().expect("run cadet")
}

/// A fresh, empty directory for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cadet-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// A path under the repository root.
pub fn repo(relative: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(relative)
}

pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

pub fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// `cadet audit --out OUT` of the planted head on `frames` (a file or a
/// folder): the records and summary every server stream must match.
pub fn audit_planted(frames: &Path, out: &Path) {
    audit_planted_with(frames, out, &[]);
}

/// `cadet audit` of the planted head on `frames` into `out`, with `extra` flags.
pub fn audit_planted_with(frames: &Path, out: &Path, extra: &[&str]) {
    let model = repo("fixtures/planted_head.onnx");
    let mut args = vec!["audit", "--quiet", "--model", model.to_str().unwrap(), "--out", out.to_str().unwrap()];
    args.extend(["--frames", frames.to_str().unwrap()]);
    args.extend(extra);
    let run = cadet(&args);
    assert!(run.status.success(), "cadet audit failed: {}", stderr(&run));
}

/// `scenes` synthetic SpurGen frames (for the planted head) in a fresh
/// directory, and their files in order.
pub fn synth_frames(name: &str, scenes: usize) -> (PathBuf, Vec<PathBuf>) {
    let dir = temp_dir(name);
    let out = cadet(&["frames", "synth", "--out", dir.to_str().unwrap(), "--scenes", &scenes.to_string()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    (dir, files)
}

/// The planted head's fixture frames, in order.
pub fn planted_frames() -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(repo("fixtures/frames/planted")).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    files
}

/// A multipart/form-data body, built by hand so tests can also break it.
#[derive(Debug)]
pub struct Multipart {
    boundary: String,
    body: Vec<u8>,
}

impl Default for Multipart {
    fn default() -> Self {
        Self::new()
    }
}

impl Multipart {
    pub fn new() -> Self {
        Self { boundary: "cadet-test-boundary-7d1f".into(), body: Vec::new() }
    }
    #[must_use]
    pub fn text(mut self, name: &str, value: &str) -> Self {
        let head = format!("--{}\r\nContent-Disposition: form-data; name=\"{name}\"\r\n\r\n", self.boundary);
        self.body.extend_from_slice(head.as_bytes());
        self.body.extend_from_slice(value.as_bytes());
        self.body.extend_from_slice(b"\r\n");
        self
    }
    #[must_use]
    pub fn file(mut self, name: &str, file_name: &str, bytes: &[u8]) -> Self {
        let head = format!(
            "--{}\r\nContent-Disposition: form-data; name=\"{name}\"; filename=\"{file_name}\"\r\nContent-Type: application/octet-stream\r\n\r\n",
            self.boundary
        );
        self.body.extend_from_slice(head.as_bytes());
        self.body.extend_from_slice(bytes);
        self.body.extend_from_slice(b"\r\n");
        self
    }
    pub fn content_type(&self) -> String {
        format!("multipart/form-data; boundary={}", self.boundary)
    }
    pub fn finish(mut self) -> Vec<u8> {
        self.body.extend_from_slice(format!("--{}--\r\n", self.boundary).as_bytes());
        self.body
    }
}

/// `frame` as a distinct file of the same content: its header padded by
/// `8 * k` more spaces (JSON allows them; the data offsets are from the
/// header's end), so it is no copy (the server refuses one, the
/// audit does not audit one).
pub fn padded(frame: &[u8], k: usize) -> Vec<u8> {
    let header_len = u64::from_le_bytes(frame[..8].try_into().unwrap()) as usize;
    let mut out = ((header_len + 8 * k) as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&frame[8..8 + header_len]);
    out.extend(std::iter::repeat_n(b' ', 8 * k));
    out.extend_from_slice(&frame[8 + header_len..]);
    out
}
