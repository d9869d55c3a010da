//! `cadet bench`: the fixed JSON contract, determinism, flags, outputs, and
//! the paper's claims.

use serde_json::Value;

use crate::{cadet, temp_dir};

fn bench_json(args: &[&str]) -> Value {
    let mut all = vec!["bench", "--format", "json", "--quiet"];
    all.extend_from_slice(args);
    let out = cadet(&all);
    assert!(out.status.success(), "stderr: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON object")
}

fn without_timing(mut v: Value) -> Value {
    v.as_object_mut().unwrap().remove("timing");
    v
}

#[test]
fn json_has_every_fixed_key() {
    let v = bench_json(&["--seeds", "1", "--scenes", "60"]);
    for path in [
        "/composition/scenes",
        "/composition/environments/sunny",
        "/composition/environments/rain",
        "/composition/environments/night",
        "/composition/categories/0/name",
        "/composition/categories/0/role",
        "/composition/categories/0/count",
        "/composition/categories/0/mean_rho",
        "/composition/categories/0/mean_influence",
        "/controlled/methods/0/name",
        "/controlled/methods/0/clean/precision",
        "/controlled/methods/0/clean/recall",
        "/controlled/methods/0/clean/f1",
        "/controlled/methods/0/noise_f1/0.5",
        "/controlled/methods/0/noise_f1/1.0",
        "/controlled/methods/0/noise_f1/1.5",
        "/probe/modules/0/csi_rho",
        "/probe/modules/0/csi_gt",
        "/probe/modules/0/csi_ins",
        "/probe/modules/0/masked_pct",
        "/matrix/planners/0/name",
        "/matrix/planners/0/modules/1/flag_f1",
        "/matrix/planners/0/modules/0/csi_ins",
        "/matrix/planners/0/modules/0/csi_rho",
        "/matrix/planners/0/modules/0/cri",
        "/matrix/planners/0/modules/0/ccs",
        "/matrix/planners/0/modules/0/masked_pct",
        "/ablation/configs/0/recall_global",
        "/ablation/configs/0/recall_local",
        "/sensitivity/theta/0/value",
        "/sensitivity/rho_hi/0/f1",
        "/sensitivity/lambda/0/f1",
        "/tcm/csi_ins_base",
        "/tcm/csi_ins_tcm",
        "/tcm/inserted_flag_rate",
        "/tcm/largest_correction/base_m",
        "/tcm/largest_correction/tcm_m",
        "/timing/agents_audited",
        "/timing/audit_ns_per_agent",
        "/timing/total_s",
    ] {
        assert!(v.pointer(path).is_some(), "missing {path}");
    }
    let names = |p: &str, key: &str| -> Vec<String> {
        v.pointer(p).unwrap().as_array().unwrap().iter().map(|r| r[key].as_str().unwrap().to_string()).collect()
    };
    assert_eq!(names("/matrix/planners", "name"), ["weak", "default", "strong", "causal-heavy"]);
    assert_eq!(
        names("/matrix/planners/0/modules", "name"),
        ["none", "random-k", "confidence-k", "influence-only", "physics-only", "invariance-only", "pcr"]
    );
    assert_eq!(names("/ablation/configs", "name"), ["influence-only", "influence+physics", "pcr"]);
    assert_eq!(names("/composition/categories", "name"), ["vehicle", "pedestrian", "tree", "mailbox", "billboard"]);
    assert!(v.pointer("/matrix/planners/0/modules/0/flag_f1").unwrap().is_null(), "no module has no flag F1");
}

#[test]
fn same_seed_same_report_and_other_seed_base_differs() {
    let a = without_timing(bench_json(&["--seeds", "2", "--scenes", "45"]));
    let b = without_timing(bench_json(&["--seeds", "2", "--scenes", "45"]));
    assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&b).unwrap());
    let c = without_timing(bench_json(&["--seeds", "2", "--scenes", "45", "--seed-base", "1000"]));
    assert_ne!(a["controlled"], c["controlled"]);
}

#[test]
fn removal_takes_the_audit_name_too() {
    // `mask` is `cadet audit`'s name for the bench's `null`: the same report.
    let null = without_timing(bench_json(&["--seeds", "1", "--scenes", "30", "--removal", "null"]));
    let mask = without_timing(bench_json(&["--seeds", "1", "--scenes", "30", "--removal", "mask"]));
    assert_eq!(null, mask);
    assert_eq!(mask["config"]["removal"], "null");
}

#[test]
fn bad_flags_exit_2_with_a_clear_message() {
    for (args, needle) in [
        (vec!["bench", "--seeds", "0"], "--seeds must be at least 1"),
        (vec!["bench", "--theta", "1.5"], "--theta must be a finite number in [0, 1]"),
        (vec!["bench", "--theta", "NaN"], "--theta"),
        (vec!["bench", "--rho-lo", "0.7", "--rho-hi", "0.6"], "--rho-lo (0.7) must not exceed --rho-hi (0.6)"),
        (vec!["bench", "--lambda", "-1"], "--lambda"),
        (vec!["bench", "--min-influence-m", "-1"], "--min-influence-m must be a finite number >= 0"),
        (vec!["bench", "--scenes", "2"], "--scenes must be at least 3"),
        (vec!["bench", "--seeds", "many"], "seeds"),
        (vec!["bench", "--format", "yaml"], "format"),
    ] {
        let out = cadet(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
}

#[test]
fn out_dir_gets_tables_csv_json_and_figures() {
    let dir = temp_dir("out");
    let out = cadet(&["bench", "--seeds", "1", "--scenes", "60", "--quiet", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let markdown = String::from_utf8(out.stdout).unwrap();
    assert!(markdown.contains("Table II") && markdown.contains("| pcr |"));
    for f in [
        "tables.md",
        "bench.json",
        "composition.csv",
        "controlled.csv",
        "probe.csv",
        "matrix.csv",
        "ablation.csv",
        "sensitivity.csv",
        "tcm.csv",
    ] {
        assert!(dir.join(f).is_file(), "missing {f}");
    }
    let svgs: Vec<_> =
        std::fs::read_dir(&dir).unwrap().filter_map(Result::ok).filter(|e| e.path().extension().is_some_and(|x| x == "svg")).collect();
    assert!(svgs.len() >= 5, "expected the figures, got {}", svgs.len());
    let json: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("bench.json")).unwrap()).unwrap();
    assert!(json.pointer("/controlled/methods").is_some());
    let csv = std::fs::read_to_string(dir.join("controlled.csv")).unwrap();
    assert!(csv.lines().next().unwrap().starts_with("method,p,p_sd,r,r_sd,f1,f1_sd"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_second_run_into_the_same_folder_replaces_the_first_whole_or_not_at_all() {
    let dir = temp_dir("out-set");
    let run =
        |theta: &str| cadet(&["bench", "--seeds", "1", "--scenes", "30", "--quiet", "--theta", theta, "--out", dir.to_str().unwrap()]);
    assert!(run("0.5").status.success());
    let first = std::fs::read_to_string(dir.join("bench.json")).unwrap();
    assert!(dir.join("largest_correction.svg").is_file(), "a default run has a largest correction");
    // A folder in the way of one file: the run fails naming it, and every
    // file of the first run is as it was (no mix of two runs).
    std::fs::remove_file(dir.join("timing.csv")).unwrap();
    std::fs::create_dir_all(dir.join("timing.csv").join("inside")).unwrap();
    let failed = run("0.9");
    assert_eq!(failed.status.code(), Some(1));
    assert!(crate::stderr(&failed).contains("timing.csv"), "{}", crate::stderr(&failed));
    assert_eq!(std::fs::read_to_string(dir.join("bench.json")).unwrap(), first);
    assert!(!std::fs::read_dir(&dir).unwrap().any(|e| e.unwrap().file_name().to_string_lossy().ends_with(".tmp")), "no temporary left");
    std::fs::remove_dir_all(dir.join("timing.csv")).unwrap();
    // theta 1 flags nothing: no scene qualifies for the largest correction,
    // which is null (not a made-up scene 0 at 0 m), its figure is gone, and
    // PCR's precision is undefined.
    assert!(run("1").status.success());
    let json: Value = serde_json::from_str(&std::fs::read_to_string(dir.join("bench.json")).unwrap()).unwrap();
    assert_eq!(json.pointer("/tcm/largest_correction"), Some(&Value::Null));
    assert!(!dir.join("largest_correction.svg").exists(), "the first run's figure would contradict this run's tables");
    let pcr = json["controlled"]["methods"].as_array().unwrap().iter().find(|m| m["name"] == "pcr").unwrap();
    assert_eq!(pcr["clean"]["precision"], Value::Null, "nothing flagged: precision is undefined");
    assert_eq!(pcr["clean"]["recall"], 0.0);
    assert!(std::fs::read_to_string(dir.join("tables.md")).unwrap().contains("No scene qualifies for the largest correction"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn seeds_past_the_largest_are_refused() {
    let out = cadet(&["bench", "--seeds", "2", "--seed-base", "18446744073709551615", "--scenes", "3"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(crate::stderr(&out).contains("use a --seed-base of at most 18446744073709551614"), "{}", crate::stderr(&out));
}

#[test]
fn out_path_that_is_a_file_is_refused() {
    let file = std::env::temp_dir().join(format!("cadet-cli-file-{}", std::process::id()));
    std::fs::write(&file, "keep me").unwrap();
    let out = cadet(&["bench", "--seeds", "1", "--scenes", "30", "--out", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep me", "nothing already stored is lost");
    // A folder under that file cannot be made: the same bad flag, for bench and audit alike.
    let under = file.join("sub");
    let out = cadet(&["bench", "--seeds", "1", "--scenes", "30", "--out", under.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot be made: "), "{}", String::from_utf8_lossy(&out.stderr));
    let (model, frames) = (crate::repo("fixtures/planted_head.onnx"), crate::repo("fixtures/frames/planted"));
    let audit =
        cadet(&["audit", "--model", model.to_str().unwrap(), "--frames", frames.to_str().unwrap(), "--out", under.to_str().unwrap()]);
    assert_eq!(audit.status.code(), Some(2), "{}", String::from_utf8_lossy(&audit.stderr));
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep me");
    std::fs::remove_file(&file).ok();
}

#[test]
fn help_teaches_the_flags() {
    let out = cadet(&["bench", "--help"]);
    let text = String::from_utf8_lossy(&out.stdout);
    for flag in ["--seeds", "--seed-base", "--scenes", "--theta", "--rho-lo", "--rho-hi", "--lambda", "--format", "--out", "Examples"] {
        assert!(text.contains(flag), "help lacks {flag}");
    }
}

/// What the default bench (5 seeds x 400 scenes) must show whatever its
/// numbers: the generator follows the paper's composition, the identities
/// of the protocol hold, and every number the paper reports has one of ours
/// beside it. Whether the paper's *claims* hold is a finding, not a test:
/// the bench reports them in its paper-vs-ours table and can say no.
mod claims {
    use super::bench_json;
    use serde_json::Value;

    fn f(v: &Value, path: &str) -> f64 {
        v.pointer(path).and_then(Value::as_f64).unwrap_or_else(|| panic!("no number at {path}"))
    }

    fn by_name<'a>(list: &'a Value, name: &str) -> &'a Value {
        list.as_array().unwrap().iter().find(|r| r["name"] == name).unwrap_or_else(|| panic!("no row {name}"))
    }

    fn check(seed_base: &str) {
        let v = bench_json(&["--seed-base", seed_base]);
        // The paper's composition (Table I): the generator's frequencies.
        let cats = &v["composition"]["categories"];
        for (name, paper) in [("vehicle", 402.0), ("pedestrian", 153.0), ("tree", 851.0), ("mailbox", 204.0), ("billboard", 171.0)] {
            let count = f(by_name(cats, name), "/count");
            assert!((count - paper).abs() <= 0.15 * paper, "{name} count {count} vs paper {paper}");
        }
        // The degeneracy of CSI-rho is an identity: physics-only masks the probe's set.
        for planner in v["matrix"]["planners"].as_array().unwrap() {
            let m = &planner["modules"];
            assert_eq!(f(by_name(m, "physics-only"), "/csi_rho"), 1.0, "degenerate CSI-rho on {}", planner["name"]);
        }
        // Under sigma `none` (the default, the paper's protocol) lambda cannot act.
        assert_eq!(v["config"]["stability"], "none");
        let lambda: Vec<f64> = v["sensitivity"]["lambda"].as_array().unwrap().iter().map(|p| p["f1"].as_f64().unwrap()).collect();
        assert!(lambda.iter().all(|&x| x == lambda[0]), "lambda moved F1 under sigma none: {lambda:?}");
        // Every number of the paper has one of ours.
        assert_eq!(v["paper"]["missing"], 0);
        assert!(v["paper"]["rows"].as_array().unwrap().len() > 200);
    }

    #[test]
    fn hold_for_seed_base_0() {
        check("0");
    }

    #[test]
    fn hold_for_seed_base_1000() {
        check("1000");
    }
}
