//! Bounded, seeded mutation tests: a few hundred mutants of the fixture
//! frames (header length, JSON header, shapes, offsets, dtypes, metadata,
//! byte flips, truncation) through the frame reader and through the upload
//! route. Every mutant gets a named problem from the reader, and a 4xx or a
//! completed run from the server: never a 5xx, a panic, or a stored upload
//! of a rejected request.

use std::path::PathBuf;

use axum::http::StatusCode;
use cadet_server::frames::{FrameLimits, read_frame};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

use crate::api::harness;
use crate::{Multipart, planted_frames, temp_dir};

const SEED: u64 = 0x00C0_FFEE;
const READER_MUTANTS: usize = 400;
const UPLOAD_MUTANTS: usize = 160;

/// A frame file split into its parts.
struct Parsed {
    header: serde_json::Map<String, Value>,
    data: Vec<u8>,
}

fn split(bytes: &[u8]) -> Parsed {
    let len = usize::try_from(u64::from_le_bytes(bytes[..8].try_into().unwrap())).unwrap();
    let header = serde_json::from_slice(&bytes[8..8 + len]).unwrap();
    Parsed { header, data: bytes[8 + len..].to_vec() }
}

fn join(header: &serde_json::Map<String, Value>, data: &[u8]) -> Vec<u8> {
    let text = serde_json::to_vec(header).unwrap();
    let mut out = (text.len() as u64).to_le_bytes().to_vec();
    out.extend(text);
    out.extend_from_slice(data);
    out
}

/// A value a mutated dimension or offset takes: small, at the edges, or huge.
fn odd_number(rng: &mut ChaCha8Rng) -> Value {
    match rng.random_range(0..6) {
        0 => Value::from(0),
        1 => Value::from(rng.random_range(1..64)),
        2 => Value::from(u64::from(u32::MAX)),
        3 => Value::from(1_u64 << 40),
        4 => Value::from(-1),
        _ => Value::from(rng.random_range(0..100_000)),
    }
}

/// One mutant of `base`, with what was done to it.
fn mutant(base: &[u8], rng: &mut ChaCha8Rng) -> (String, Vec<u8>) {
    let Parsed { mut header, mut data } = split(base);
    let tensors: Vec<String> = header.keys().filter(|k| *k != "__metadata__").cloned().collect();
    let tensor = tensors[rng.random_range(0..tensors.len())].clone();
    match rng.random_range(0..9) {
        0 => {
            let mut out = base.to_vec();
            let len = match rng.random_range(0..4) {
                0 => 0,
                1 => u64::MAX,
                2 => base.len() as u64 + rng.random_range(1..1000),
                _ => rng.random_range(1..base.len() as u64),
            };
            out[..8].copy_from_slice(&len.to_le_bytes());
            (format!("header length {len}"), out)
        }
        1 => {
            let dims = rng.random_range(0..5);
            let shape: Vec<Value> = (0..dims).map(|_| odd_number(rng)).collect();
            header[&tensor]["shape"] = Value::from(shape.clone());
            (format!("`{tensor}` shape {shape:?}"), join(&header, &data))
        }
        2 => {
            let dtype = ["F16", "F64", "I32", "I64", "BOOL", "U8", "XX", "f32", ""][rng.random_range(0..9)];
            header[&tensor]["dtype"] = Value::from(dtype);
            (format!("`{tensor}` dtype {dtype}"), join(&header, &data))
        }
        3 => {
            let offsets = [odd_number(rng), odd_number(rng)];
            header[&tensor]["data_offsets"] = Value::from(offsets.to_vec());
            (format!("`{tensor}` offsets {offsets:?}"), join(&header, &data))
        }
        4 => {
            let keys = ["class_names", "timestep_s", "environment", "frame_id", "plan_is_delta"];
            let key = keys[rng.random_range(0..keys.len())];
            let junk = ["", "[", "{}", "nan", "-1", "[\"a\",", "1e999", "true"][rng.random_range(0..8)];
            if let Some(Value::Object(meta)) = header.get_mut("__metadata__") {
                meta.insert(key.to_string(), Value::from(junk));
            }
            (format!("metadata {key} = {junk:?}"), join(&header, &data))
        }
        5 => {
            header.remove(&tensor);
            (format!("`{tensor}` removed"), join(&header, &data))
        }
        6 => {
            let mut out = join(&header, &data);
            let header_end = 8 + usize::try_from(u64::from_le_bytes(out[..8].try_into().unwrap())).unwrap();
            let at = rng.random_range(8..header_end);
            out[at] ^= 1 << rng.random_range(0..8);
            (format!("header byte {at} flipped"), out)
        }
        7 => {
            let flips = rng.random_range(1..16);
            for _ in 0..flips {
                if data.is_empty() {
                    break;
                }
                let at = rng.random_range(0..data.len());
                data[at] = rng.random();
            }
            // Some flips make NaN or infinite values; some only move numbers.
            (format!("{flips} data bytes overwritten"), join(&header, &data))
        }
        _ => {
            let out = join(&header, &data);
            let keep = rng.random_range(0..out.len());
            (format!("truncated to {keep} bytes"), out[..keep].to_vec())
        }
    }
}

fn bases() -> Vec<Vec<u8>> {
    planted_frames().iter().map(|p| std::fs::read(p).unwrap()).collect()
}

#[test]
fn every_mutant_gets_a_named_problem_or_reads_cleanly_from_the_reader() {
    let dir = temp_dir("fuzz-reader");
    std::fs::create_dir_all(&dir).unwrap();
    let bases = bases();
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let mut rejected = 0;
    for k in 0..READER_MUTANTS {
        let (what, bytes) = mutant(&bases[k % bases.len()], &mut rng);
        let path: PathBuf = dir.join(format!("mutant_{k:03}.safetensors"));
        std::fs::write(&path, &bytes).unwrap();
        let read = std::panic::catch_unwind(|| read_frame(&path, &FrameLimits::default()))
            .unwrap_or_else(|_| panic!("mutant {k} ({what}) made the reader panic"));
        match read {
            Ok(frame) => assert!(!frame.agents.is_empty(), "mutant {k} ({what}) read with no agents"),
            Err(e) => {
                rejected += 1;
                assert!(!e.problems.is_empty() && e.to_string().len() > 20, "mutant {k} ({what}): {e}");
            }
        }
    }
    assert!(rejected > READER_MUTANTS / 2, "most mutants are invalid frames; only {rejected} were refused");
    std::fs::remove_dir_all(&dir).ok();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_mutant_upload_gets_a_4xx_or_a_completed_run() {
    let h = harness("fuzz-upload", |_| {});
    let bases = bases();
    let mut rng = ChaCha8Rng::seed_from_u64(SEED ^ 1);
    let mut accepted = Vec::new();
    for k in 0..UPLOAD_MUTANTS {
        let (what, bytes) = mutant(&bases[k % bases.len()], &mut rng);
        let form = Multipart::new().text("model", "planted_head").file("frames", &format!("m{k}.safetensors"), &bytes);
        let reply = h.post(form).await;
        match reply.status {
            StatusCode::ACCEPTED => {
                let id = reply.json()["id"].as_str().unwrap().to_string();
                let events = h.stream(&id, None).await;
                let run = h.get(&format!("/api/audits/{id}")).await.json();
                assert_eq!(run["status"], "done", "mutant {k} ({what}) was accepted but its run did not complete: {events:?}");
                accepted.push(id);
            }
            s if s.is_client_error() => {
                let code = reply.error_code();
                assert!(!code.is_empty() && code != "internal", "mutant {k} ({what}): {s} {code}");
            }
            s => panic!("mutant {k} ({what}) got {s}: {}", reply.text()),
        }
    }
    let runs = h.get("/api/audits").await.json();
    assert_eq!(runs.as_array().unwrap().len(), accepted.len(), "only accepted uploads are stored");
    let uploads = std::fs::read_dir(h.data.join("uploads")).unwrap().count();
    assert_eq!(uploads, accepted.len(), "no rejected upload left files");
}
