//! The audit server's throughput against `cadet audit` on the same frames
//! and model, its time to the first streamed event, and what it does at
//! the queue limit. Run with `cargo bench -p cadet-server --bench server`
//! (`-- --repeats 5 --scenes 2000` to change the sizes); prints a Markdown
//! table and writes target/bench-server.json.
//!
//! Both sides use the same worker count. The direct side is the whole
//! `cadet audit` process (start, model load, audit); the server side is
//! from the first byte of the upload to the summary event, so it pays for
//! the upload, the validation of every frame and the storage of every
//! event as well.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a benchmark that cannot set up should fail loudly
#![allow(clippy::disallowed_methods)] // a benchmark times things

use std::io::{BufRead, BufReader};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const CADET: &str = env!("CARGO_BIN_EXE_cadet");

fn repo(relative: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(relative)
}

fn arg(args: &[String], name: &str, default: usize) -> usize {
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

struct Server(Child, u16);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn start(data: &Path, extra: &[&str]) -> Server {
    let port = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let child = Command::new(CADET)
        .args(["serve", "--addr", &format!("127.0.0.1:{port}"), "--models"])
        .arg(repo("fixtures"))
        .arg("--data")
        .arg(data)
        .args(extra)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let server = Server(child, port);
    let agent = agent();
    let deadline = Instant::now() + Duration::from_secs(20);
    while agent.get(format!("http://127.0.0.1:{port}/healthz")).call().is_err() {
        assert!(Instant::now() < deadline, "server did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
    server
}

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder().http_status_as_error(false).timeout_global(Some(Duration::from_secs(600))).build().into()
}

fn multipart(model: &str, files: &[PathBuf]) -> (String, Vec<u8>) {
    let boundary = "cadet-bench-boundary";
    let mut body = format!("--{boundary}\r\nContent-Disposition: form-data; name=\"model\"\r\n\r\n{model}\r\n").into_bytes();
    for f in files {
        let name = f.file_name().unwrap().to_str().unwrap();
        body.extend_from_slice(
            format!("--{boundary}\r\nContent-Disposition: form-data; name=\"frames\"; filename=\"{name}\"\r\nContent-Type: application/octet-stream\r\n\r\n").as_bytes(),
        );
        body.extend_from_slice(&std::fs::read(f).unwrap());
        body.extend_from_slice(b"\r\n");
    }
    body.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
    (format!("multipart/form-data; boundary={boundary}"), body)
}

struct ServerRun {
    total_s: f64,
    accepted_s: f64,
    first_event_s: f64,
    frames: usize,
}

/// The body at a fixed rate, as a link slower than the CPU delivers it.
struct Paced<'a> {
    body: &'a [u8],
    sent: usize,
    started: Instant,
    bytes_per_s: f64,
}

impl std::io::Read for Paced<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.sent >= self.body.len() {
            return Ok(0);
        }
        let due = loop {
            let due = (self.started.elapsed().as_secs_f64() * self.bytes_per_s) as usize;
            if due > self.sent {
                break due.min(self.body.len());
            }
            std::thread::sleep(Duration::from_micros(500));
        };
        let n = (due - self.sent).min(buf.len()).min(64 << 10);
        buf[..n].copy_from_slice(&self.body[self.sent..self.sent + n]);
        self.sent += n;
        Ok(n)
    }
}

fn server_run(port: u16, content_type: &str, body: &[u8], bytes_per_s: Option<f64>) -> ServerRun {
    let agent = agent();
    let t0 = Instant::now();
    let request = agent.post(format!("http://127.0.0.1:{port}/api/audits")).header("Content-Type", content_type);
    let mut r = match bytes_per_s {
        None => request.send(body),
        Some(rate) => {
            let mut paced = Paced { body, sent: 0, started: Instant::now(), bytes_per_s: rate };
            request.send(ureq::SendBody::from_reader(&mut paced))
        }
    }
    .unwrap();
    assert_eq!(r.status().as_u16(), 202, "{}", r.body_mut().read_to_string().unwrap_or_default());
    let accepted_s = t0.elapsed().as_secs_f64();
    let reply: serde_json::Value = serde_json::from_str(&r.body_mut().read_to_string().unwrap()).unwrap();
    let id = reply["id"].as_str().unwrap();
    let stream =
        agent.get(format!("http://127.0.0.1:{port}/api/audits/{id}/events")).header("Accept", "application/x-ndjson").call().unwrap();
    let mut first_event_s = None;
    let mut frames = 0;
    for line in BufReader::new(stream.into_body().into_reader()).lines() {
        let line = line.unwrap();
        first_event_s.get_or_insert_with(|| t0.elapsed().as_secs_f64());
        if line.starts_with("{\"type\":\"frame\"") {
            frames += 1;
        }
    }
    ServerRun { total_s: t0.elapsed().as_secs_f64(), accepted_s, first_event_s: first_event_s.unwrap_or(f64::NAN), frames }
}

/// `cadet audit --out`: the same outputs the server keeps (records,
/// summary, summary.md, figures).
fn direct_run(model: &Path, frames: &Path, workers: usize, out: &Path) -> f64 {
    let t0 = Instant::now();
    let out = Command::new(CADET)
        .args(["audit", "--quiet", "--workers", &workers.to_string(), "--out"])
        .arg(out)
        .arg("--model")
        .arg(model)
        .arg("--frames")
        .arg(frames)
        .stdout(Stdio::null())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    t0.elapsed().as_secs_f64()
}

/// The frame set of one model: synthetic SpurGen frames for the planted
/// head; the six SparseDrive-shaped fixture frames, copied, for that head.
fn frame_set(model: &str, scenes: usize, dir: &Path) -> Vec<PathBuf> {
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).unwrap();
    if model == "planted_head" {
        let ok = Command::new(CADET).args(["frames", "synth", "--scenes", &scenes.to_string(), "--out"]).arg(dir).output().unwrap();
        assert!(ok.status.success());
    } else {
        let sources: Vec<PathBuf> = {
            let mut v: Vec<PathBuf> = std::fs::read_dir(repo("fixtures/frames/sparsedrive")).unwrap().map(|e| e.unwrap().path()).collect();
            v.sort();
            v
        };
        for i in 0..scenes {
            std::fs::copy(&sources[i % sources.len()], dir.join(format!("frame_{i:05}.safetensors"))).unwrap();
        }
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    files
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let repeats = arg(&args, "--repeats", 5).max(1);
    let scenes = arg(&args, "--scenes", 2000);
    let workers = arg(&args, "--workers", std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get));
    let work = std::env::temp_dir().join(format!("cadet-bench-server-{}", std::process::id()));
    let mut rows = Vec::new();
    let mut paced = Vec::new();
    println!(
        "| model | frames | direct frames/s | server frames/s (upload included) | server / direct | server frames/s after 202 | 202 after | first event after |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|");
    for (model, count) in [("planted_head", scenes), ("sparsedrive_head", scenes / 4)] {
        let frames_dir = work.join(model);
        let files = frame_set(model, count, &frames_dir);
        let data = work.join(format!("{model}-data"));
        let server = start(&data, &["--workers", &workers.to_string()]);
        let (content_type, body) = multipart(model, &files);
        let model_path = repo(&format!("fixtures/{model}.onnx"));
        // One warm-up of each (page cache, session pool), then alternate so drift hits both.
        direct_run(&model_path, &frames_dir, workers, &work.join("direct-out"));
        server_run(server.1, &content_type, &body, None);
        let (mut direct, mut served, mut after_accept, mut accepted, mut first) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for _ in 0..repeats {
            direct.push(files.len() as f64 / direct_run(&model_path, &frames_dir, workers, &work.join("direct-out")));
            let run = server_run(server.1, &content_type, &body, None);
            assert_eq!(run.frames, files.len());
            served.push(files.len() as f64 / run.total_s);
            after_accept.push(files.len() as f64 / (run.total_s - run.accepted_s));
            accepted.push(run.accepted_s * 1e3);
            first.push(run.first_event_s * 1e3);
        }
        let (direct, served, after_accept) = (median(direct), median(served), median(after_accept));
        let (accepted_ms, first_ms) = (median(accepted), median(first));
        let ratio = served / direct;
        println!(
            "| {model} | {} | {direct:.0} | {served:.0} | {ratio:.2} | {after_accept:.0} | {accepted_ms:.0} ms | {first_ms:.0} ms |",
            files.len()
        );
        // A link slower than the CPU: the body paced so that sending it takes
        // as long as `cadet audit` takes. The server then has idle CPU while it
        // waits for parts, and ablates the frames that have arrived.
        let direct_s = files.len() as f64 / direct;
        let rate = body.len() as f64 / direct_s;
        let (mut paced_total, mut paced_upload) = (Vec::new(), Vec::new());
        for _ in 0..repeats {
            let run = server_run(server.1, &content_type, &body, Some(rate));
            assert_eq!(run.frames, files.len());
            paced_total.push(run.total_s * 1e3);
            paced_upload.push(run.accepted_s * 1e3);
        }
        let (paced_total_ms, paced_upload_ms) = (median(paced_total), median(paced_upload));
        paced.push(format!(
            "| {model} | {} | {:.1} MB/s | {paced_upload_ms:.0} ms | {:.0} ms | {:.0} ms | {:.0} ms |",
            files.len(),
            rate / 1e6,
            paced_total_ms - paced_upload_ms,
            files.len() as f64 / after_accept * 1e3,
            direct_s * 1e3,
        ));
        rows.push(serde_json::json!({
            "model": model, "frames": files.len(), "workers": workers, "repeats": repeats,
            "direct_frames_per_s": direct, "server_frames_per_s": served, "ratio": ratio,
            "server_frames_per_s_after_accept": after_accept, "accepted_ms": accepted_ms, "first_event_ms": first_ms,
            "upload_bytes": body.len(),
            "paced": { "bytes_per_s": rate, "upload_ms": paced_upload_ms, "after_upload_ms": paced_total_ms - paced_upload_ms },
        }));
        drop(server);
    }
    println!("\nupload paced to take as long as `cadet audit` (a link slower than the CPU):\n");
    println!("| model | frames | paced at | upload | audit left after the upload | after a full-speed upload | `cadet audit` |");
    println!("|---|---:|---:|---:|---:|---:|---:|");
    for line in &paced {
        println!("{line}");
    }

    // At the queue limit: one run at a time, one waiting; eight clients at once.
    let files = frame_set("planted_head", scenes, &work.join("queue"));
    let (content_type, body) = multipart("planted_head", &files);
    let server = start(&work.join("queue-data"), &["--jobs", "1", "--queue", "1", "--workers", &workers.to_string()]);
    let outcomes: Vec<(u16, Option<String>, f64)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..8)
            .map(|_| {
                let (content_type, body, port) = (&content_type, &body, server.1);
                scope.spawn(move || {
                    let t0 = Instant::now();
                    match agent().post(format!("http://127.0.0.1:{port}/api/audits")).header("Content-Type", content_type).send(&body[..]) {
                        Ok(r) => {
                            let retry = r.headers().get("retry-after").and_then(|v| v.to_str().ok()).map(str::to_string);
                            (r.status().as_u16(), retry, t0.elapsed().as_secs_f64() * 1e3)
                        }
                        // The server answered before reading the body and closed; the client saw a reset.
                        Err(_) => (0, None, t0.elapsed().as_secs_f64() * 1e3),
                    }
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let accepted = outcomes.iter().filter(|o| o.0 == 202).count();
    let refused: Vec<&(u16, Option<String>, f64)> = outcomes.iter().filter(|o| o.0 == 503).collect();
    let refused_ms = if refused.is_empty() { f64::NAN } else { median(refused.iter().map(|o| o.2).collect()) };
    println!(
        "\nqueue limit (--jobs 1 --queue 1, 8 clients at once): {accepted} accepted, {} refused with 503 (Retry-After: {}), median refusal in {refused_ms:.1} ms",
        refused.len(),
        refused.first().and_then(|o| o.1.clone()).unwrap_or_else(|| "-".into())
    );
    drop(server);
    let report = serde_json::json!({ "throughput": rows, "queue_limit": { "clients": 8, "accepted": accepted, "refused": refused.len(), "refusal_ms_median": refused_ms } });
    let out = repo("target/bench-server.json");
    std::fs::write(&out, serde_json::to_string_pretty(&report).unwrap()).unwrap();
    println!("wrote {}", out.display());
    let _ = std::fs::remove_dir_all(&work);
}
