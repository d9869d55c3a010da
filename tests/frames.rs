//! `cadet frames inspect | validate | synth`.

use crate::{cadet, repo, stderr, stdout, temp_dir};

#[test]
fn every_malformed_fixture_is_rejected_with_its_reason() {
    for (file, needle) in [
        ("truncated.safetensors", "not a valid safetensors file"),
        ("lying_header.safetensors", "not a valid safetensors file"),
        ("nan_box.safetensors", "tensor `agent_boxes` has a NaN or infinite value"),
        ("wrong_shape.safetensors", "tensor `agent_boxes` has shape [6, 6], expected [N, 7]"),
        ("n_zero.safetensors", "no agents (N = 0)"),
        ("bad_class.safetensors", "class index 5, outside the 5 class_names"),
        ("bad_metadata.safetensors", "metadata `class_names`"),
        ("mismatched_n.safetensors", "tensor `agent_score` has shape [5], expected [6]"),
        ("wrong_dtype.safetensors", "tensor `agent_class` has dtype f32, expected i64"),
    ] {
        let path = repo(&format!("fixtures/malformed/{file}"));
        let out = cadet(&["frames", "validate", path.to_str().unwrap()]);
        assert_eq!(out.status.code(), Some(1), "{file}");
        let text = stdout(&out);
        assert!(text.contains("INVALID") && text.contains(needle), "{file}: {text}");
        assert!(!stderr(&out).contains("panicked"), "{file}");
        // The wrong-shape file must not also report a bogus N for the other tensors.
        if file == "wrong_shape.safetensors" {
            assert!(!text.contains("expected [0, 2]"), "{text}");
        }
    }
}

#[test]
fn validate_lists_every_file_and_fails_if_any_is_invalid() {
    let good = repo("fixtures/frames/planted");
    let out = cadet(&["frames", "validate", good.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stdout(&out));
    assert!(stdout(&out).contains("8 of 8 files valid"));
    let bad = repo("fixtures/malformed");
    let out = cadet(&["frames", "validate", good.to_str().unwrap(), bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stdout(&out).contains("8 of 17 files valid"), "{}", stdout(&out));
    let missing = cadet(&["frames", "validate", "/nonexistent/frame.safetensors"]);
    assert_eq!(missing.status.code(), Some(1));
    assert!(stdout(&missing).contains("cannot read the file"));
}

#[test]
fn inspect_summarises_a_frame() {
    let path = repo("fixtures/frames/sparsedrive/frame_000.safetensors");
    let out = cadet(&["frames", "inspect", path.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    for needle in ["agents       50", "agent_features", "f32 [50, 256]", "ego_features", "gt_plan 6 steps", "environment"] {
        assert!(text.contains(needle), "missing {needle:?} in\n{text}");
    }
    // A folder: each of its frame files.
    let folder = repo("fixtures/frames/planted");
    let out = cadet(&["frames", "inspect", folder.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(stdout(&out).matches("frame_id").count(), 8, "{}", stdout(&out));
    let empty = crate::temp_dir("inspect-empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = cadet(&["frames", "inspect", empty.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains(&format!("no frame files (*.safetensors) in {}", empty.display())), "{}", stderr(&out));
    assert!(!stderr(&out).contains("subfolders"), "no hint where there is no subfolder: {}", stderr(&out));
    // Frames one folder down are not found, and the message says why.
    std::fs::create_dir_all(empty.join("day")).unwrap();
    std::fs::copy(folder.join("frame_000.safetensors"), empty.join("day/frame_000.safetensors")).unwrap();
    let out = cadet(&["frames", "inspect", empty.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("(a folder's own files only: its subfolders are not searched)"), "{}", stderr(&out));
    // A reader that leaves early (`| head -1`) ends the listing quietly. (The
    // 448 highway frames' listing is far more than a pipe's buffer holds, so
    // the writes after the close fail.)
    let many = repo("fixtures/highway/frames");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_cadet"))
        .args(["frames", "inspect", many.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let closed = child.wait_with_output().unwrap();
    assert_eq!(closed.status.code(), Some(0), "{}", String::from_utf8_lossy(&closed.stderr));
    assert!(closed.stderr.is_empty(), "{}", String::from_utf8_lossy(&closed.stderr));
    let bad = repo("fixtures/malformed/nan_box.safetensors");
    let out = cadet(&["frames", "inspect", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("NaN"));
}

#[test]
fn synth_writes_valid_frames_with_ground_truth() {
    let dir = temp_dir("synth");
    let out = cadet(&["frames", "synth", "--out", dir.to_str().unwrap(), "--scenes", "12", "--seed", "3"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let files: Vec<_> = std::fs::read_dir(&dir).unwrap().filter_map(Result::ok).collect();
    assert_eq!(files.len(), 12);
    let out = cadet(&["frames", "validate", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stdout(&out));
    let one = dir.join("seed3-scene0000.safetensors");
    let text = stdout(&cadet(&["frames", "inspect", one.to_str().unwrap()]));
    assert!(text.contains("agent_features") && text.contains("f32 [") && text.contains("gt_plan 6 steps"), "{text}");
    let negative = cadet(&["frames", "synth", "--out", dir.to_str().unwrap(), "--noise", "-1"]);
    assert_eq!(negative.status.code(), Some(2));
    assert!(stderr(&negative).contains("--noise must be a number from 0 to 100, got -1 (sigma, m)"), "{}", stderr(&negative));
    // So is a noise that would make every value infinite, before anything is written.
    let vast = cadet(&["frames", "synth", "--out", dir.join("vast").to_str().unwrap(), "--noise", "1e300"]);
    assert_eq!(vast.status.code(), Some(2));
    assert!(stderr(&vast).contains("--noise must be a number from 0 to 100, got 1e300 (sigma, m)"), "{}", stderr(&vast));
    assert!(!dir.join("vast").exists());
    // An --out that is a file is a bad flag too, as for cadet audit.
    let file = crate::temp_dir("synth-out-file").join("taken");
    std::fs::create_dir_all(file.parent().unwrap()).unwrap();
    std::fs::write(&file, b"x").unwrap();
    let taken = cadet(&["frames", "synth", "--out", file.to_str().unwrap(), "--scenes", "3"]);
    assert_eq!(taken.status.code(), Some(2), "{}", stderr(&taken));
    assert!(stderr(&taken).contains("exists and is not a directory"), "{}", stderr(&taken));
    assert_eq!(cadet(&["frames", "synth", "--out", dir.to_str().unwrap(), "--scenes", "100001"]).status.code(), Some(2));
    // Beyond SpurGen's own limit too, the file limit is what is named, not the noise's unit.
    let huge = cadet(&["frames", "synth", "--out", dir.to_str().unwrap(), "--scenes", "2000000"]);
    assert_eq!(huge.status.code(), Some(2));
    assert!(stderr(&huge).contains("at most 100000 frame files") && !stderr(&huge).contains("sigma"), "{}", stderr(&huge));
    // Files already there are never overwritten (the name does not say the
    // noise level they were written with), and nothing is written then.
    let before = std::fs::read(&one).unwrap();
    let again_noisy = cadet(&["frames", "synth", "--out", dir.to_str().unwrap(), "--scenes", "13", "--seed", "3", "--noise", "1"]);
    assert_eq!(again_noisy.status.code(), Some(1));
    assert!(stderr(&again_noisy).starts_with("cadet frames synth: "), "{}", stderr(&again_noisy));
    assert!(stderr(&again_noisy).contains("already holds 12 of the 13 frame files"), "{}", stderr(&again_noisy));
    assert_eq!(std::fs::read(&one).unwrap(), before);
    assert!(!dir.join("seed3-scene0012.safetensors").exists());
    // The same seed gives the same bytes, whatever the process (the metadata
    // map used to be written in hash order).
    let again = temp_dir("synth-again");
    assert!(cadet(&["frames", "synth", "--out", again.to_str().unwrap(), "--scenes", "12", "--seed", "3"]).status.success());
    for file in std::fs::read_dir(&dir).unwrap().filter_map(Result::ok) {
        let twin = again.join(file.file_name());
        assert_eq!(std::fs::read(file.path()).unwrap(), std::fs::read(&twin).unwrap(), "{} differs between two runs", twin.display());
    }
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_dir_all(&again).ok();
}

#[test]
fn files_that_are_not_regular_files_are_refused_without_being_read() {
    let dir = temp_dir("not-regular");
    std::fs::create_dir_all(&dir).unwrap();
    // A pipe with no writer: opening it to read would wait for ever.
    let fifo = dir.join("a.safetensors");
    assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    std::os::unix::fs::symlink("/nonexistent/frame.safetensors", dir.join("b.safetensors")).unwrap();
    std::fs::copy(repo("fixtures/frames/planted/frame_000.safetensors"), dir.join("c.safetensors")).unwrap();
    let out = cadet(&["frames", "validate", dir.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let text = stdout(&out);
    assert!(text.contains("not a regular file (a frame is one .safetensors file)"), "{text}");
    assert!(text.contains("b.safetensors") && text.contains("1 of 3 files valid"), "the broken link is listed: {text}");
    // A device has no end: it is refused, not read.
    let out = cadet(&["frames", "validate", "/dev/zero"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stdout(&out).contains("not a regular file"), "{}", stdout(&out));
    // Nor is a file of 0 bytes, which is what a kernel file says it holds
    // (/proc/kmsg blocks when read).
    std::fs::write(dir.join("d.safetensors"), b"").unwrap();
    for empty in [dir.join("d.safetensors"), std::path::PathBuf::from("/proc/self/status")] {
        let out = cadet(&["frames", "validate", empty.to_str().unwrap()]);
        assert_eq!(out.status.code(), Some(1));
        assert!(stdout(&out).contains("empty (0 bytes)"), "{}", stdout(&out));
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
