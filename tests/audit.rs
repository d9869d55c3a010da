//! `cadet audit` with the fixture heads: the planted answer, the
//! SparseDrive-shaped path, frames from Python, batched vs naive planning,
//! and every kind of bad input.

use std::path::{Path, PathBuf};
use std::process::Command;

use cadet_core::planner::{Fill, Planner, RemovalBatch};
use cadet_core::record::FrameRecord;
use cadet_server::engine::OnnxPlanner;
use cadet_server::frames::{FrameLimits, read_frame};
use cadet_server::settings::{Device, EngineSettings};
use serde_json::Value;

use crate::{cadet, repo, stderr, temp_dir};

fn records(dir: &Path) -> Vec<FrameRecord> {
    std::fs::read_to_string(dir.join("audit.jsonl")).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn audit(model: &str, frames: &[&Path], out: &Path, extra: &[&str]) -> std::process::Output {
    let model = repo(model);
    let mut args = vec!["audit", "--quiet", "--model", model.to_str().unwrap(), "--out", out.to_str().unwrap(), "--frames"];
    args.extend(frames.iter().map(|p| p.to_str().unwrap()));
    args.extend_from_slice(extra);
    cadet(&args)
}

/// The Python with the tools' requirements (`CADET_PYTHON`, else python3).
fn python() -> Command {
    Command::new(std::env::var("CADET_PYTHON").unwrap_or_else(|_| "python3".into()))
}

fn python_ok(out: &std::process::Output) {
    assert!(
        out.status.success(),
        "python failed (install tools/requirements.txt, as scripts/test.sh does, or set CADET_PYTHON): {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn in_corridor_closing(a: &cadet_core::record::AgentRecord) -> bool {
    (a.class == "vehicle" || a.class == "pedestrian") && a.y_m.abs() - 0.5 * a.width_m < 2.0 && a.x_m > 0.0
}

#[test]
fn planted_reliance_is_found_on_synthetic_frames() {
    let frames = temp_dir("planted-frames");
    let out_dir = temp_dir("planted-audit");
    assert!(cadet(&["frames", "synth", "--out", frames.to_str().unwrap(), "--scenes", "150", "--seed", "11"]).status.success());
    let out = audit("fixtures/planted_head.onnx", &[&frames], &out_dir, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let recs = records(&out_dir);
    assert_eq!(recs.len(), 150);
    let (mut tp, mut fp, mut fn_) = (0, 0, 0);
    let mut causal_flagged_by_influence = 0;
    for r in &recs {
        for a in &r.agents {
            let planted = a.class == "mailbox";
            match (a.flagged, planted) {
                (true, true) => tp += 1,
                (true, false) => fp += 1,
                (false, true) => fn_ += 1,
                _ => {}
            }
            if in_corridor_closing(a) {
                assert!(!a.flagged, "PCR flagged an in-corridor causal agent in {}", r.frame_id);
                causal_flagged_by_influence += usize::from(a.flagged_influence_only);
            }
        }
    }
    let precision = f64::from(tp) / f64::from(tp + fp);
    let recall = f64::from(tp) / f64::from(tp + fn_);
    assert!(precision >= 0.9 && recall >= 0.9, "precision {precision}, recall {recall}");
    assert!(causal_flagged_by_influence > 20, "influence-only should flag causal agents too, flagged {causal_flagged_by_influence}");
    // The summary's fixed keys, and the figures.
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(out_dir.join("summary.json")).unwrap()).unwrap();
    for key in [
        "/frames",
        "/agents",
        "/influence_causal",
        "/influence_spurious",
        "/influence_ratio",
        "/max_spurious_influence_per_frame",
        "/flags_per_frame/pcr",
        "/flags_per_frame/influence_only",
        "/csi_rho/base",
        "/csi_rho/influence_tcm",
        "/csi_rho/pcr_tcm",
        "/open_loop/base/stp3/l2_1s",
        "/open_loop/pcr_tcm/uniad/col_avg",
        "/open_loop/influence_tcm/stp3/l2_avg",
        "/internal/flagged_before",
        "/internal/causal_before",
        "/internal/causal_after",
        "/internal/spurious_region_before",
        "/internal/spurious_region_after",
        "/audit_ms_per_frame",
        "/internal_ms_per_frame",
        "/plan_ms_single",
    ] {
        assert!(summary.pointer(key).is_some(), "summary.json lacks {key}");
    }
    assert!(summary["flags_per_frame"]["pcr"].as_f64().unwrap() < summary["flags_per_frame"]["influence_only"].as_f64().unwrap());
    let md = std::fs::read_to_string(out_dir.join("summary.md")).unwrap();
    assert!(md.contains("Causal-to-spurious ratio") && md.contains("At t (the UniAD aggregation)") && md.contains("Collision per horizon"));
    // Synthetic frames log 3 s with future boxes: every frame is in every open-loop value.
    assert_eq!((summary["open_loop_frames"].as_u64(), summary["open_loop_collision_frames"].as_u64()), (Some(150), Some(150)));
    assert_eq!(summary["open_loop_frames_incomplete"].as_u64(), Some(0));
    assert!(md.contains("Open-loop L2 over 150 frames, collision over the same frames."), "{md}");
    assert!(summary["internal"]["causal_after"].is_number(), "the internal effect is measured by default");
    let skipped = temp_dir("planted-no-internal");
    let out = audit("fixtures/planted_head.onnx", &[&frames], &skipped, &["--no-internal"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let lean: Value = serde_json::from_str(&std::fs::read_to_string(skipped.join("summary.json")).unwrap()).unwrap();
    assert!(lean["internal"]["causal_after"].is_null() && lean["internal_ms_per_frame"].is_null());
    assert_eq!(lean["flags_per_frame"], summary["flags_per_frame"], "skipping the diagnostic changes no flag");
    std::fs::remove_dir_all(&skipped).ok();
    for f in ["internal.svg", "sensitivity_0.svg", "flags_0.svg"] {
        assert!(out_dir.join(f).is_file(), "missing figure {f}");
    }
    std::fs::remove_dir_all(&frames).ok();
    std::fs::remove_dir_all(&out_dir).ok();
}

#[test]
fn sparsedrive_head_plans_are_the_decoded_best_modes() {
    let frames = repo("fixtures/frames/sparsedrive");
    let out_dir = temp_dir("sparsedrive");
    let out = audit("fixtures/sparsedrive_head.onnx", &[&frames], &out_dir, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let recs = records(&out_dir);
    assert_eq!(recs.len(), 6);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&frames).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    let mut cmd = python();
    cmd.arg(repo("tools/python/reference_plan.py")).arg(repo("fixtures/sparsedrive_head.onnx")).args(&files);
    let reference = cmd.output().unwrap();
    python_ok(&reference);
    let reference: Vec<Value> = serde_json::from_slice(&reference.stdout).unwrap();
    for (r, expected) in recs.iter().zip(&reference) {
        let plan = expected["plan"].as_array().unwrap();
        assert_eq!(plan.len(), r.plan_base.len());
        for (got, want) in r.plan_base.iter().zip(plan) {
            for k in 0..2 {
                let w = want[k].as_f64().unwrap();
                assert!((got[k] - w).abs() < 1e-4, "{}: {got:?} vs {want}", r.frame_id);
            }
        }
        // Deltas are cumulated: the plan moves forward monotonically.
        assert!(r.plan_base.windows(2).all(|w| w[1][0] > w[0][0]), "{:?}", r.plan_base);
    }
    std::fs::remove_dir_all(&out_dir).ok();
}

/// The boxes head's plan (fixtures/README.md): brake for every agent in the
/// corridor ahead as if it stood still, `a = clip(sum d_i, 0, 8)`.
fn boxes_head_plan(boxes: &[(f64, f64, f64)], ego_vx: f64) -> Vec<[f64; 2]> {
    let v = ego_vx.max(0.0);
    let demand: f64 = boxes
        .iter()
        .filter(|(x, y, width)| y.abs() - width / 2.0 < 2.0 && *x > 0.0)
        .map(|(x, _, _)| 3.0 * (3.0 * v / x.max(1.0)).min(1.0))
        .sum();
    let a = demand.clamp(0.0, 8.0);
    (1..=6)
        .map(|k| {
            let te = (0.5 * f64::from(k)).min(v / a.max(1e-3));
            [v * te - 0.5 * a * te * te, 0.0]
        })
        .collect()
}

#[test]
fn a_head_that_reads_the_boxes_and_the_ego_velocity_is_audited() {
    let frames = repo("fixtures/frames/planted");
    let out_dir = temp_dir("boxes-head");
    let out = audit("fixtures/boxes_head.onnx", &[&frames], &out_dir, &[]);
    assert!(out.status.success(), "a head may take the frame's descriptive tensors: {}", stderr(&out));
    let recs = records(&out_dir);
    assert_eq!(recs.len(), 8);
    let mut relied_upon = 0;
    for (r, path) in recs.iter().zip(crate::planted_frames()) {
        let frame = read_frame(&path, &FrameLimits::default()).unwrap();
        let boxes: Vec<(f64, f64, f64)> = frame.agents.iter().map(|a| (a.x_m, a.y_m, a.width_m)).collect();
        let expected = boxes_head_plan(&boxes, frame.ego.vx_mps);
        for (got, want) in r.plan_base.iter().zip(&expected) {
            assert!((got[0] - want[0]).abs() < 1e-4 && got[1] == 0.0, "{}: {:?} vs {expected:?}", r.frame_id, r.plan_base);
        }
        for a in &r.agents {
            let in_corridor_ahead = a.y_m.abs() - 0.5 * a.width_m < 2.0 && a.x_m > 0.0;
            if !in_corridor_ahead {
                assert_eq!(a.influence_raw_m, 0.0, "{}: agent {} off the corridor moved the plan", r.frame_id, a.index);
            }
            relied_upon += usize::from(in_corridor_ahead && a.influence_raw_m > 0.0);
        }
    }
    assert!(relied_upon > 0, "the head brakes for the agents in its corridor");
    std::fs::remove_dir_all(&out_dir).ok();
}

#[test]
fn agents_below_the_minimum_score_are_kept_in_the_scene_but_not_audited() {
    let frames = temp_dir("min-score-frames");
    assert!(cadet(&["frames", "synth", "--out", frames.to_str().unwrap(), "--scenes", "40", "--seed", "5"]).status.success());
    let (all_dir, some_dir) = (temp_dir("min-score-all"), temp_dir("min-score-some"));
    assert!(audit("fixtures/planted_head.onnx", &[&frames], &all_dir, &["--min-score", "0"]).status.success());
    let out = audit("fixtures/planted_head.onnx", &[&frames], &some_dir, &["--min-score", "0.8"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let summary = |dir: &Path| -> Value { serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap() };
    let (all, some) = (records(&all_dir), records(&some_dir));
    let mut skipped = 0;
    for (a, s) in all.iter().zip(&some) {
        assert_eq!(a.n_skipped, 0);
        assert_eq!(a.plan_base, s.plan_base, "{}: skipped agents stay in the scene the head plans", a.frame_id);
        let below: Vec<&cadet_core::record::AgentRecord> = s.agents.iter().filter(|x| x.score < 0.8).collect();
        assert_eq!(s.n_skipped, below.len(), "{}", s.frame_id);
        skipped += below.len();
        for x in below {
            assert!(!x.audited && !x.flagged && !x.flagged_influence_only && !x.protected, "{}: {x:?}", s.frame_id);
            assert_eq!((x.influence_raw_m, x.influence, x.influence_rel, x.pcr, x.influence_rel_tcm), (0.0, 0.0, 0.0, 0.0, None));
        }
        assert!(s.agents.iter().filter(|x| x.score >= 0.8).all(|x| x.audited));
        assert!(a.agents.iter().all(|x| x.audited));
    }
    assert!(skipped > 0, "synthetic frames have weak detections below 0.8");
    assert_eq!(
        (summary(&some_dir)["agents_skipped"].as_u64(), summary(&some_dir)["min_score"].as_f64()),
        (Some(skipped as u64), Some(0.8))
    );
    assert_eq!(summary(&all_dir)["agents_skipped"], 0);
    assert!(
        std::fs::read_to_string(some_dir.join("summary.md"))
            .unwrap()
            .contains(&format!("({skipped} below the minimum detection score 0.8"))
    );
    for bad in ["1.5", "-0.1", "NaN"] {
        let out = audit("fixtures/planted_head.onnx", &[&frames], &temp_dir("min-score-bad"), &["--min-score", bad]);
        assert_eq!(out.status.code(), Some(2), "{bad}");
        assert!(stderr(&out).contains("--min-score must be a finite number in [0, 1]"), "{bad}: {}", stderr(&out));
    }
    for dir in [frames, all_dir, some_dir] {
        std::fs::remove_dir_all(dir).ok();
    }
}

#[test]
fn frames_written_from_python_are_audited() {
    let frames = temp_dir("python-frames");
    let out_dir = temp_dir("python-audit");
    let mut cmd = python();
    cmd.arg(repo("tools/python/cadet_frames.py"))
        .args(["random", "--layout", "planted", "--frames", "6", "--seed", "5", "--out"])
        .arg(&frames);
    python_ok(&cmd.output().unwrap());
    let out = audit("fixtures/planted_head.onnx", &[&frames], &out_dir, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let recs = records(&out_dir);
    assert_eq!(recs.len(), 6);
    let flagged: usize = recs.iter().map(|r| r.agents.iter().filter(|a| a.flagged).count()).sum();
    assert!(recs.iter().flat_map(|r| &r.agents).filter(|a| a.flagged).all(|a| a.class == "mailbox"));
    assert!(flagged > 0, "the planted mailboxes should be flagged");
    std::fs::remove_dir_all(&frames).ok();
    std::fs::remove_dir_all(&out_dir).ok();
}

#[test]
fn batched_and_one_call_per_ablation_agree() {
    let settings = EngineSettings { ort_library: None, intra_threads: 1, device: Device::Cpu };
    for (head, dir) in
        [("fixtures/sparsedrive_head.onnx", "fixtures/frames/sparsedrive"), ("fixtures/planted_head.onnx", "fixtures/frames/planted")]
    {
        let planner = OnnxPlanner::load(&repo(head), &settings).unwrap();
        for entry in std::fs::read_dir(repo(dir)).unwrap() {
            let frame = read_frame(&entry.unwrap().path(), &FrameLimits::default()).unwrap();
            let n = frame.agents.len();
            let batch = RemovalBatch::ablation(n);
            let batched = planner.plan_batch(&frame, &batch).unwrap();
            for row in 0..batch.rows() {
                let mut one = RemovalBatch::new(n);
                one.push_row(batch.removed(row), Fill::Drop);
                let alone = planner.plan_batch(&frame, &one).unwrap();
                for (a, b) in batched.plan(row).iter().zip(alone.plan(0)) {
                    assert!((a[0] - b[0]).abs() <= 1e-5 && (a[1] - b[1]).abs() <= 1e-5, "{head} row {row}: {a:?} vs {b:?}");
                }
            }
        }
    }
}

#[test]
fn same_frames_same_records_with_one_or_two_workers() {
    let frames = repo("fixtures/frames/planted");
    let (a, b) = (temp_dir("det-a"), temp_dir("det-b"));
    assert!(audit("fixtures/planted_head.onnx", &[&frames], &a, &["--workers", "1"]).status.success());
    assert!(audit("fixtures/planted_head.onnx", &[&frames], &b, &["--workers", "2"]).status.success());
    assert_eq!(std::fs::read(a.join("audit.jsonl")).unwrap(), std::fs::read(b.join("audit.jsonl")).unwrap());
    for removal in ["zero", "mean"] {
        let out = audit("fixtures/planted_head.onnx", &[&frames], &b, &["--removal", removal]);
        assert!(out.status.success(), "{removal}: {}", stderr(&out));
        assert_eq!(records(&b).len(), 8);
    }
    std::fs::remove_dir_all(&a).ok();
    std::fs::remove_dir_all(&b).ok();
}

#[test]
fn models_that_break_the_contract_are_rejected_with_the_reason() {
    let frames = repo("fixtures/frames/planted");
    let out_dir = temp_dir("bad-models");
    let garbage = out_dir.with_extension("onnx");
    std::fs::write(&garbage, b"definitely not an onnx model").unwrap();
    for (model, needle) in [
        (repo("fixtures/bad_batch_head.onnx"), "declares a fixed batch of 2"),
        (repo("fixtures/no_mask_head.onnx"), "no input `agent_padding_mask`"),
        (repo("fixtures/old_opset_head.onnx"), "imports ONNX opset 13; the contract needs 17 or later"),
        (garbage.clone(), "cannot load the ONNX model"),
        (PathBuf::from("/nonexistent/head.onnx"), "does not exist"),
        (repo("fixtures/frames"), "is a directory, not an ONNX file"),
    ] {
        let out = cadet(&[
            "audit",
            "--quiet",
            "--model",
            model.to_str().unwrap(),
            "--frames",
            frames.to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
        ]);
        assert_eq!(out.status.code(), Some(1), "{}", model.display());
        let err = stderr(&out);
        assert!(err.contains(needle), "{}: {err}", model.display());
        assert!(!err.contains("panicked"), "{err}");
    }
    // Frames that do not fit the model: each frame's reason names the tensor.
    let sd = repo("fixtures/frames/sparsedrive");
    let out = audit("fixtures/planted_head.onnx", &[&sd], &out_dir, &[]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(err.contains("tensor `agent_features` has shape [50, 256], the model declares [-1, 16]"), "{err}");
    std::fs::remove_file(&garbage).ok();
    std::fs::remove_dir_all(&out_dir).ok();
}

#[test]
fn malformed_frames_are_skipped_named_and_fail_the_run() {
    let good = repo("fixtures/frames/planted");
    let bad = repo("fixtures/malformed");
    let out_dir = temp_dir("mixed");
    let out = audit("fixtures/planted_head.onnx", &[&good, &bad], &out_dir, &[]);
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert!(err.contains("9 frame(s) could not be audited") && err.contains("nan_box.safetensors") && err.contains("NaN"), "{err}");
    assert_eq!(records(&out_dir).len(), 8, "the valid frames are still audited and written");
    // summary.json says so too, a file and its reason each, as summary.md.
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(out_dir.join("summary.json")).unwrap()).unwrap();
    let not_audited = summary["frames_not_audited"].as_array().unwrap();
    assert_eq!((summary["frames"].as_u64(), not_audited.len()), (Some(8), 9));
    let nan = not_audited.iter().find(|r| r["file"].as_str().unwrap().ends_with("nan_box.safetensors")).unwrap();
    assert!(nan["reason"].as_str().unwrap().contains("NaN"), "{nan}");
    let md = std::fs::read_to_string(out_dir.join("summary.md")).unwrap();
    assert!(md.contains("## Frames not audited (9)") && md.contains("nan_box.safetensors`: tensor `agent_boxes` has a NaN"), "{md}");
    std::fs::remove_dir_all(&out_dir).ok();
}

#[test]
fn bad_flags_and_a_missing_runtime_library_get_clear_errors() {
    let frames = repo("fixtures/frames/planted");
    let model = repo("fixtures/planted_head.onnx");
    let base = ["audit", "--model", model.to_str().unwrap(), "--frames", frames.to_str().unwrap()];
    for (extra, code, needle) in [
        (vec!["--theta", "2"], 2, "theta"),
        (vec!["--workers", "0"], 2, "--workers must be at least 1, got 0"),
        (vec!["--intra-threads", "100000"], 2, "--intra-threads 100000 is more threads than this machine's"),
        (vec!["--removal", "blur"], 2, "blur"),
        (vec!["--min-score", "1.5"], 2, "cadet audit: --min-score must be"),
        (vec!["--ort-lib", "/nonexistent/libonnxruntime.so"], 1, "ONNX Runtime library"),
    ] {
        let mut args: Vec<&str> = base.to_vec();
        args.extend(extra.iter());
        let out = cadet(&args);
        assert_eq!(out.status.code(), Some(code), "{extra:?}: {}", stderr(&out));
        assert!(stderr(&out).contains(needle), "{extra:?}: {}", stderr(&out));
    }
}

#[test]
fn an_ort_dylib_path_that_names_no_file_is_an_error_not_a_fall_back() {
    let out_dir = temp_dir("ort-dylib-missing");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cadet"))
        .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")
        .args(["audit", "--quiet", "--model", repo("fixtures/planted_head.onnx").to_str().unwrap()])
        .args(["--frames", repo("fixtures/frames/planted/frame_000.safetensors").to_str().unwrap(), "--out", out_dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success(), "a missing library must not be passed over for the project's own");
    assert!(stderr(&out).contains("looked at /nonexistent/libonnxruntime.so."), "{}", stderr(&out));
    std::fs::remove_dir_all(&out_dir).ok();
}

#[test]
fn a_runtime_library_named_relative_to_the_working_folder_is_the_one_loaded() {
    // dlopen reads a bare file name as a library to look for in the
    // system's folders, and ort tries the binary's folder first: the
    // file found here must be the one loaded.
    let library = std::env::var_os("ORT_DYLIB_PATH")
        .map_or_else(|| repo(".cache/onnxruntime/libonnxruntime.so.1.31.1"), std::path::PathBuf::from)
        .canonicalize()
        .expect("the ONNX Runtime library the tests use");
    let (folder, name) = (library.parent().unwrap(), library.file_name().unwrap().to_str().unwrap());
    let model = repo("fixtures/planted_head.onnx").canonicalize().unwrap();
    let frame = repo("fixtures/frames/planted/frame_000.safetensors").canonicalize().unwrap();
    let out_dir = temp_dir("relative-ort-lib");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cadet"))
        .current_dir(folder)
        .env_remove("ORT_DYLIB_PATH")
        .args(["audit", "--quiet", "--ort-lib", name, "--model", model.to_str().unwrap()])
        .args(["--frames", frame.to_str().unwrap(), "--out", out_dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    std::fs::remove_dir_all(&out_dir).ok();
}

/// The files of a folder, by name, with their bytes (its folders left out).
fn folder_files(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap()))
        .collect()
}

#[test]
fn an_audit_into_a_used_folder_leaves_only_its_own_files_and_a_failed_one_leaves_it_as_it_was() {
    let (synth, _) = crate::synth_frames("reuse-out-frames", 60);
    let one = repo("fixtures/frames/planted/frame_000.safetensors");
    let used = temp_dir("reuse-out");
    let fresh = temp_dir("reuse-out-fresh");
    assert!(audit("fixtures/planted_head.onnx", &[&synth], &used, &[]).status.success());
    let first = folder_files(&used);
    assert!(first.keys().any(|n| n.starts_with("flags_1") || n.starts_with("sensitivity_1")), "{:?}", first.keys());
    // A second audit of one frame: exactly the files it writes into an
    // empty folder, no figure of the first run's frames beside them.
    assert!(audit("fixtures/planted_head.onnx", &[&one], &used, &[]).status.success());
    assert!(audit("fixtures/planted_head.onnx", &[&one], &fresh, &[]).status.success());
    let (second, alone) = (folder_files(&used), folder_files(&fresh));
    assert_eq!(second.keys().collect::<Vec<_>>(), alone.keys().collect::<Vec<_>>());
    assert_eq!(second["audit.jsonl"], alone["audit.jsonl"]);
    let md = String::from_utf8_lossy(&alone["summary.md"]).into_owned();
    assert!(md.contains("\n\n1 frame, 6 agents; theta 0.5"), "one frame is counted in the singular: {md}");
    // An audit that fails changes nothing there, and leaves no folder where
    // there was none.
    let malformed = repo("fixtures/malformed");
    assert_eq!(audit("fixtures/planted_head.onnx", &[&malformed], &used, &[]).status.code(), Some(1));
    assert_eq!(folder_files(&used), second, "nothing stored is lost, no temporary file is left");
    // One file of the set that cannot be written (a folder where the
    // report goes): the run fails naming it, and the earlier run's
    // audit.jsonl and summary.json stay, not a mix of two runs.
    std::fs::remove_file(used.join("summary.md")).unwrap();
    std::fs::create_dir_all(used.join("summary.md").join("inside")).unwrap();
    let before = folder_files(&used);
    let blocked = audit("fixtures/planted_head.onnx", &[&synth], &used, &[]);
    assert_eq!(blocked.status.code(), Some(1), "{}", stderr(&blocked));
    assert!(stderr(&blocked).contains("summary.md: a folder is in the way of this file"), "{}", stderr(&blocked));
    assert_eq!(folder_files(&used), before, "no file of the earlier run replaced, no temporary file left");
    assert!(used.join("summary.md").join("inside").is_dir());
    let never = temp_dir("reuse-out-never");
    assert_eq!(audit("fixtures/planted_head.onnx", &[&malformed], &never, &[]).status.code(), Some(1));
    assert!(!never.exists());
    for d in [&synth, &used, &fresh] {
        std::fs::remove_dir_all(d).ok();
    }
}

#[test]
fn the_summary_says_which_removal_tcm_used_and_the_influence_is_the_same_for_each() {
    let frames = repo("fixtures/frames/planted");
    let mut influence = Vec::new();
    for removal in ["mask", "zero", "mean", "prototype"] {
        let out_dir = temp_dir(&format!("removal-{removal}"));
        assert!(audit("fixtures/planted_head.onnx", &[&frames], &out_dir, &["--removal", removal]).status.success());
        let summary: Value = serde_json::from_str(&std::fs::read_to_string(out_dir.join("summary.json")).unwrap()).unwrap();
        assert_eq!(summary["removal"], removal);
        // Only prototype removal has a dictionary: 4 prototypes over the 8 frames' 48 agents, every one.
        let dictionary = (removal == "prototype").then(|| serde_json::json!({"prototypes": 4, "queries": 48, "queries_offered": 48}));
        assert_eq!(summary.get("dictionary"), dictionary.as_ref(), "{removal}");
        let md = std::fs::read_to_string(out_dir.join("summary.md")).unwrap();
        assert!(md.contains(&format!("TCM removal {removal} — ")), "{md}");
        let records = std::fs::read_to_string(out_dir.join("audit.jsonl")).unwrap();
        influence.push(
            records
                .lines()
                .flat_map(|l| serde_json::from_str::<Value>(l).unwrap()["agents"].as_array().unwrap().clone())
                .map(|a| a["influence_raw"].as_f64().unwrap())
                .collect::<Vec<_>>(),
        );
        std::fs::remove_dir_all(&out_dir).ok();
    }
    // The ablation drops each agent whatever the removal: its influence is the same.
    assert!(influence.windows(2).all(|w| w[0] == w[1]));
}

#[test]
fn prototype_tcm_plans_the_mean_over_the_sets_dictionary_the_same_in_any_order() {
    use cadet_core::method::tcm::{DICTIONARY_QUERIES, DictionarySample, PROTOTYPES};
    // 90 files (the six fixture frames, 15 versions each, distinct files
    // by their padding): 4,500 agents, more than the dictionary takes, so
    // the sample draws.
    let fixture = repo("fixtures/frames/sparsedrive");
    let mut originals: Vec<PathBuf> = std::fs::read_dir(&fixture).unwrap().map(|e| e.unwrap().path()).collect();
    originals.sort();
    let dir = temp_dir("proto-frames");
    std::fs::create_dir_all(&dir).unwrap();
    let paths: Vec<PathBuf> = (0..90)
        .map(|i| {
            let path = dir.join(format!("f{i:03}.safetensors"));
            std::fs::write(&path, crate::padded(&std::fs::read(&originals[i % originals.len()]).unwrap(), i)).unwrap();
            path
        })
        .collect();
    let reversed: Vec<&Path> = paths.iter().rev().map(PathBuf::as_path).collect();
    let (a, b, c) = (temp_dir("proto-a"), temp_dir("proto-b"), temp_dir("proto-c"));
    for (out_dir, frames, workers) in [(&a, vec![dir.as_path()], "1"), (&b, vec![dir.as_path()], "2"), (&c, reversed, "2")] {
        let out = audit("fixtures/sparsedrive_head.onnx", &frames, out_dir, &["--removal", "prototype", "--workers", workers]);
        assert!(out.status.success(), "{}", stderr(&out));
    }
    assert_eq!(std::fs::read(a.join("audit.jsonl")).unwrap(), std::fs::read(b.join("audit.jsonl")).unwrap());
    // The files in the opposite order: the same dictionary, and sums over
    // the set (sigma, the summary's means) exact, so every record and the
    // summary are the same to the bit.
    let mut backwards = records(&c);
    backwards.reverse();
    assert_eq!(records(&a), backwards);
    let untimed = |dir: &Path| {
        let mut summary: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
        for timing in ["audit_ms_per_frame", "plan_ms_single", "internal_ms_per_frame"] {
            summary.as_object_mut().unwrap().remove(timing);
        }
        summary
    };
    assert_eq!(untimed(&a), untimed(&c));
    // The dictionary again, from the files in the audit's (name) order.
    let settings = EngineSettings { ort_library: None, intra_threads: 1, device: Device::Cpu };
    let planner = OnnxPlanner::load(&repo("fixtures/sparsedrive_head.onnx"), &settings).unwrap();
    let frames: Vec<_> = paths.iter().map(|p| read_frame(p, &FrameLimits::default()).unwrap()).collect();
    let mut sample = DictionarySample::new(planner.query_dim());
    for frame in &frames {
        let mut queries = Vec::new();
        planner.queries(frame, &mut queries);
        sample.offer(&queries);
    }
    assert_eq!(sample.len(), DICTIONARY_QUERIES, "the test draws");
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(a.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["dictionary"], serde_json::json!({"prototypes": 4, "queries": 4096, "queries_offered": 4500}));
    let prototypes = sample.fit().prototypes;
    assert_eq!(prototypes.len(), PROTOTYPES);
    let recs = records(&a);
    assert_eq!(recs.len(), frames.len());
    let close = |x: &[[f64; 2]], y: &[[f64; 2]]| x.iter().zip(y).all(|(p, q)| (p[0] - q[0]).abs() <= 1e-5 && (p[1] - q[1]).abs() <= 1e-5);
    let mut flagged_frames = 0;
    for (frame, rec) in frames.iter().zip(&recs) {
        let flagged: Vec<bool> = rec.agents.iter().map(|x| x.flagged).collect();
        if !flagged.contains(&true) {
            // Nothing to substitute: the full scene (planned in another call than the base plan).
            assert!(close(&rec.plan_tcm, &rec.plan_base), "{}: nothing flagged: {:?} vs {:?}", rec.frame_id, rec.plan_tcm, rec.plan_base);
            continue;
        }
        flagged_frames += 1;
        // Each prototype in place of every flagged agent, one call each; the plan is their mean.
        let mut mean = vec![[0.0, 0.0]; rec.plan_tcm.len()];
        for p in &prototypes {
            let mut batch = RemovalBatch::new(flagged.len());
            let k = batch.add_substitute(p.clone());
            batch.push_row(&flagged, Fill::Substitute(k));
            for (m, q) in mean.iter_mut().zip(planner.plan_batch(frame, &batch).unwrap().plan(0)) {
                m[0] += q[0] / PROTOTYPES as f64;
                m[1] += q[1] / PROTOTYPES as f64;
            }
        }
        assert!(close(&mean, &rec.plan_tcm), "{}: {mean:?} vs {:?}", rec.frame_id, rec.plan_tcm);
        assert!(!close(&rec.plan_tcm, &rec.plan_base), "{}: substituting moves the plan", rec.frame_id);
    }
    assert!(flagged_frames > 0, "the fixture frames flag something, so the average is checked");
    for d in [&dir, &a, &b, &c] {
        std::fs::remove_dir_all(d).ok();
    }
}

#[test]
fn a_frame_named_twice_is_audited_once() {
    let dir = repo("fixtures/frames/planted");
    let one = dir.join("frame_003.safetensors");
    let out_dir = temp_dir("named-twice");
    assert!(audit("fixtures/planted_head.onnx", &[&one, &dir, &one], &out_dir, &[]).status.success());
    let ids: Vec<String> = std::fs::read_to_string(out_dir.join("audit.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap()["frame_id"].as_str().unwrap().to_string())
        .collect();
    let files = std::fs::read_dir(&dir).unwrap().count();
    assert_eq!(ids.len(), files, "{ids:?}");
    assert_eq!(ids.iter().collect::<std::collections::HashSet<_>>().len(), files, "each once: {ids:?}");
    std::fs::remove_dir_all(&out_dir).ok();
}

#[test]
fn a_copy_of_a_frame_at_another_path_is_not_audited_and_changes_nothing() {
    let dir = repo("fixtures/frames/planted");
    let copies = temp_dir("frame-copies");
    std::fs::create_dir_all(&copies).unwrap();
    let first = dir.join("frame_002.safetensors");
    let (copy, second_copy) = (copies.join("again.safetensors"), copies.join("and_again.safetensors"));
    std::fs::copy(&first, &copy).unwrap();
    std::fs::copy(&first, &second_copy).unwrap();
    let (alone, with_copies) = (temp_dir("frame-copies-alone"), temp_dir("frame-copies-out"));
    assert!(audit("fixtures/planted_head.onnx", &[&dir], &alone, &[]).status.success());
    let out = audit("fixtures/planted_head.onnx", &[&dir, &copy, &second_copy], &with_copies, &[]);
    assert_eq!(out.status.code(), Some(1), "a frame not audited is exit 1: {}", stderr(&out));
    let why = format!("a copy of `{}` (the same bytes): a frame audited twice would count twice in sigma and the summary", first.display());
    assert!(stderr(&out).contains(&format!("{}: {why}", copy.display())), "{}", stderr(&out));
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(with_copies.join("summary.json")).unwrap()).unwrap();
    let not_audited = summary["frames_not_audited"].as_array().unwrap();
    assert_eq!(not_audited.len(), 2, "{not_audited:?}");
    assert_eq!(not_audited[1]["file"], second_copy.display().to_string());
    assert_eq!(not_audited[1]["reason"], why, "named as a copy of the frame kept, not of the other copy");
    // The records are those of the set without the copies: sigma saw each frame once.
    let records = |d: &Path| std::fs::read_to_string(d.join("audit.jsonl")).unwrap();
    assert_eq!(records(&with_copies), records(&alone));
    for d in [&copies, &alone, &with_copies] {
        std::fs::remove_dir_all(d).ok();
    }
}

#[test]
fn an_out_folder_another_audit_is_writing_is_refused_and_left_alone() {
    let frames = repo("fixtures/frames/planted");
    let out_dir = temp_dir("locked-out");
    std::fs::create_dir_all(&out_dir).unwrap();
    std::fs::write(out_dir.join("audit.jsonl"), "theirs\n").unwrap();
    // What a running `cadet audit --out` holds.
    let held = std::fs::File::open(&out_dir).unwrap();
    held.try_lock().unwrap();
    let out = audit("fixtures/planted_head.onnx", &[&frames], &out_dir, &[]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("another cadet audit is writing to"), "{}", stderr(&out));
    assert_eq!(std::fs::read_to_string(out_dir.join("audit.jsonl")).unwrap(), "theirs\n");
    drop(held);
    assert!(audit("fixtures/planted_head.onnx", &[&frames], &out_dir, &[]).status.success(), "free again once it ends");
}

#[test]
fn a_mean_over_no_agent_is_null_in_summary_json_and_a_dash_in_summary_md() {
    // Three highway frames whose in-lane hazard is beyond the prior's reach:
    // no agent has rho >= rho_hi.
    let frames: Vec<PathBuf> =
        ["000", "004", "008"].iter().map(|k| repo(&format!("fixtures/highway/frames/hazard+sign-00-{k}.safetensors"))).collect();
    let refs: Vec<&Path> = frames.iter().map(PathBuf::as_path).collect();
    let out_dir = temp_dir("no-causal-agent");
    let out = audit("fixtures/highway/confounded_seed0.onnx", &refs, &out_dir, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(out_dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["n_causal"].as_u64(), Some(0), "{summary}");
    assert!(summary["influence_causal"].is_null() && summary["internal"]["causal_before"].is_null(), "{summary}");
    assert!(summary["influence_ratio"].is_null() && summary["influence_spurious"].is_number(), "{summary}");
    let md = std::fs::read_to_string(out_dir.join("summary.md")).unwrap();
    assert!(md.contains("| Causal agents (rho >= 0.6), n = 0 | — |"), "{md}");
    std::fs::remove_dir_all(&out_dir).ok();
}
