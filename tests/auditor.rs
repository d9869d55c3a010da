//! The streaming auditor as a library: stage-1 results computed ahead of a
//! run (as the server does while an upload arrives) are taken over exactly,
//! and only when they were computed for the run's parameters.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use cadet_api::{Phase, RunParams};
use cadet_core::method::stability::StabilityMode;
use cadet_core::method::tcm::RemovalOperator;
use cadet_core::record::FrameRecord;
use cadet_core::{AuditParams, MinScore};
use cadet_server::engine::OnnxPlanner;
use cadet_server::frames::FrameLimits;
use cadet_server::frames::source::FrameSource;
use cadet_server::runner::{Ablated, AuditJob, Audited, EarlyAblation, Observer, OnlineAudit, audit_frames, load_planners, read_checked};
use cadet_server::settings::{Device, EngineSettings};

use crate::{planted_frames, repo, temp_dir};

/// Everything the observer hears, in order.
#[derive(Default)]
struct Heard(Vec<String>);

impl Observer for Heard {
    fn progress(&mut self, phase: Phase, done: usize, total: usize) {
        self.0.push(format!("{} {done}/{total}", phase.name()));
    }
    fn record(&mut self, index: usize, record: &FrameRecord) -> anyhow::Result<()> {
        self.0.push(format!("{index} {}", serde_json::to_string(record)?));
        Ok(())
    }
    fn rejected(&mut self, index: usize, reason: &str) {
        self.0.push(format!("{index} rejected: {reason}"));
    }
}

fn engine() -> EngineSettings {
    EngineSettings { ort_library: None, intra_threads: 1, device: Device::Cpu }
}

fn planners() -> Vec<OnnxPlanner> {
    load_planners(&repo("fixtures/planted_head.onnx"), &engine(), 2).unwrap()
}

fn job(params: AuditParams) -> AuditJob {
    AuditJob {
        run: RunParams::new(params, MinScore::REAL_FRAMES, RemovalOperator::Null, StabilityMode::Class, true).unwrap(),
        limits: FrameLimits::default(),
    }
}

fn run(sources: &[FrameSource], planners: &[OnnxPlanner], job: &AuditJob, ahead: Option<Ablated>) -> (Audited, Vec<String>) {
    let mut heard = Heard::default();
    let audited = audit_frames(sources, planners, job, ahead, &AtomicBool::new(false), &mut heard).unwrap();
    (audited, heard.0)
}

/// Stage 1 of `indices` computed ahead for `job`, every frame offered until taken.
fn ablate_ahead(sources: &[FrameSource], job: AuditJob, indices: &[usize]) -> Ablated {
    let checker = planners().remove(0);
    let early = EarlyAblation::start(planners(), job, 1 << 20);
    for &i in indices {
        let bytes = std::fs::metadata(&sources[i].path).unwrap().len() as usize;
        while !early.offer(i, read_checked(&checker, &sources[i], &job.limits).unwrap(), bytes) {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
    let mut ahead = Ablated::default();
    let back = early.finish(&mut ahead);
    assert_eq!(back.len(), 2, "the planners come back");
    ahead
}

#[test]
fn stage_one_results_computed_ahead_give_the_same_records_and_events() {
    let sources: Vec<FrameSource> = planted_frames().into_iter().map(FrameSource::at).collect();
    let planners = planners();
    let defaults = job(AuditParams::default());
    let (plain, plain_heard) = run(&sources, &planners, &defaults, None);
    assert_eq!(plain.ablated_ahead, 0);
    assert_eq!(plain_heard.iter().filter(|h| h.contains("frame_id")).count(), sources.len());

    let all: Vec<usize> = (0..sources.len()).collect();
    let ahead = ablate_ahead(&sources, defaults, &all);
    assert_eq!(ahead.len(), sources.len());
    let (reused, reused_heard) = run(&sources, &planners, &defaults, Some(ahead));
    assert_eq!(reused.ablated_ahead, sources.len(), "every frame's stage 1 is taken over");
    assert!(reused_heard == plain_heard, "results ahead changed the records or events");
    assert_eq!(serde_json::to_value(reused.summary.csi_rho).unwrap(), serde_json::to_value(plain.summary.csi_rho).unwrap());

    // Some frames ahead, the rest computed by the run.
    let odd: Vec<usize> = all.iter().copied().filter(|i| i % 2 == 1).collect();
    let (partial, partial_heard) = run(&sources, &planners, &defaults, Some(ablate_ahead(&sources, defaults, &odd)));
    assert_eq!(partial.ablated_ahead, odd.len());
    assert!(partial_heard == plain_heard, "partial results ahead changed the records or events");

    // Results for other parameters are not used (rho_lo decides the CSI-rho
    // deletion set of stage 1), and are used by a run with those parameters.
    let other = job(AuditParams::new(0.5, 0.9, 0.95, 1.0).unwrap());
    let (stale, stale_heard) = run(&sources, &planners, &defaults, Some(ablate_ahead(&sources, other, &all)));
    assert_eq!(stale.ablated_ahead, 0, "results computed for rho_lo 0.9 are not taken for rho_lo 0.2");
    assert!(stale_heard == plain_heard, "stale results ahead changed the records");
    let (other_plain, other_heard) = run(&sources, &planners, &other, None);
    assert!(other_heard != plain_heard, "rho_lo 0.9 changes the records");
    assert_ne!(other_plain.summary.csi_rho.base, plain.summary.csi_rho.base, "and the stage-1 CSI-rho deletion");
    let (other_reused, other_reused_heard) = run(&sources, &planners, &other, Some(ablate_ahead(&sources, other, &all)));
    assert_eq!(other_reused.ablated_ahead, sources.len());
    assert!(other_reused_heard == other_heard, "results ahead changed the records for rho_lo 0.9");
}

#[test]
fn a_missing_frame_file_is_rejected_the_same_way_with_or_without_results_ahead() {
    let mut sources: Vec<FrameSource> = planted_frames().into_iter().map(FrameSource::at).collect();
    sources.insert(2, FrameSource::at(PathBuf::from("/nonexistent/frame.safetensors")));
    let planners = planners();
    let defaults = job(AuditParams::default());
    let (plain, plain_heard) = run(&sources, &planners, &defaults, None);
    assert_eq!(plain.rejected.len(), 1);
    let present: Vec<usize> = (0..sources.len()).filter(|&i| i != 2).collect();
    let (reused, reused_heard) = run(&sources, &planners, &defaults, Some(ablate_ahead(&sources, defaults, &present)));
    assert_eq!(reused.ablated_ahead, present.len());
    assert!(reused_heard == plain_heard, "results ahead changed the records or the rejection");
}

/// Records as the observer heard them, `index json`, without the events.
fn records_of(heard: &[String]) -> Vec<String> {
    heard.iter().filter(|h| h.contains("frame_id")).cloned().collect()
}

#[test]
fn the_online_audit_calibrated_on_the_batch_set_gives_the_batch_records_for_mean_and_prototype() {
    let head = repo("fixtures/sparsedrive_head.onnx");
    let folder = repo("fixtures/frames/sparsedrive");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&folder).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    let sources: Vec<FrameSource> = files.iter().cloned().map(FrameSource::at).collect();
    let planners = load_planners(&head, &engine(), 1).unwrap();
    let mut plans = Vec::new();
    for operator in [RemovalOperator::Mean, RemovalOperator::Prototype] {
        let run_params = RunParams::new(AuditParams::default(), MinScore::REAL_FRAMES, operator, StabilityMode::Class, true).unwrap();
        let batch_job = AuditJob { run: run_params, limits: FrameLimits::default() };
        let (batch, heard) = run(&sources, &planners, &batch_job, None);
        // Prototype removal's dictionary pass is a phase of its own, between the two.
        let phases: Vec<&str> = heard
            .iter()
            .filter(|h| ["ablation ", "dictionary ", "masking "].iter().any(|p| h.starts_with(p)))
            .map(String::as_str)
            .collect();
        let n = sources.len();
        let mut expected = vec![format!("ablation 0/{n}")];
        expected.extend((1..=n).map(|k| format!("ablation {k}/{n}")));
        if operator == RemovalOperator::Prototype {
            expected.extend((0..=n).map(|k| format!("dictionary {k}/{n}")));
        }
        expected.extend((0..=n).map(|k| format!("masking {k}/{n}")));
        assert_eq!(phases, expected, "{}", operator.audit_name());
        let sigma: HashMap<String, f64> = batch.summary.sigma_by_class.clone().into_iter().collect();
        // Calibrated on the folder, listed as the batch lists it.
        let online =
            OnlineAudit::new(load_planners(&head, &engine(), 1).unwrap().remove(0), run_params, sigma, Some(std::slice::from_ref(&folder)))
                .unwrap();
        let calibration = online.calibration().expect("mean and prototype are calibrated");
        assert_eq!((calibration.frames, calibration.dictionary), (files.len(), batch.summary.dictionary));
        let checker = &planners[0];
        let online_records: Vec<String> = sources
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let record = online.audit(&read_checked(checker, s, &FrameLimits::default()).unwrap()).unwrap();
                format!("{i} {}", serde_json::to_string(&record).unwrap())
            })
            .collect();
        assert!(online_records == records_of(&heard), "{}: the online records differ from the batch's", operator.audit_name());
        plans.push(online_records);
    }
    assert!(plans[0] != plans[1], "mean and prototype plan differently on these frames, so the test can tell them apart");
}

#[test]
fn the_online_audit_refuses_a_missing_or_unusable_calibration_and_a_sigma_out_of_range() {
    let head = repo("fixtures/planted_head.onnx");
    let planner = || load_planners(&head, &engine(), 1).unwrap().remove(0);
    let run_with = |operator| RunParams::new(AuditParams::default(), MinScore::REAL_FRAMES, operator, StabilityMode::Class, true).unwrap();
    let refused = |operator, sigma: &[(&str, f64)], calibration: Option<&[PathBuf]>| {
        let sigma = sigma.iter().map(|&(c, s)| (c.to_string(), s)).collect();
        OnlineAudit::new(planner(), run_with(operator), sigma, calibration).unwrap_err().to_string()
    };
    assert_eq!(
        refused(RemovalOperator::Prototype, &[], None),
        "removal `prototype` needs the prototype dictionary of a set of frames, which one frame on its own does not have"
    );
    assert_eq!(refused(RemovalOperator::Null, &[("car", 1.5)], None), "sigma of class `car` is 1.5; sigma lies in [0, 1]");
    // Every unusable frame is named, with its reason; a good one is not.
    let dir = temp_dir("calibration");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(&planted_frames()[0], dir.join("a_good.safetensors")).unwrap();
    std::fs::write(dir.join("b_bad.safetensors"), b"not a frame").unwrap();
    let other_heads = repo("fixtures/frames/sparsedrive").read_dir().unwrap().next().unwrap().unwrap().path();
    std::fs::copy(other_heads, dir.join("c_other_head.safetensors")).unwrap();
    // A copy would weigh its frame twice in the mean and the dictionary.
    std::fs::copy(&planted_frames()[0], dir.join("d_copy.safetensors")).unwrap();
    let why = refused(RemovalOperator::Mean, &[], Some(std::slice::from_ref(&dir)));
    assert!(why.starts_with("3 calibration frame(s) cannot be used:\n  "), "{why}");
    assert!(
        why.contains("b_bad.safetensors: ") && why.contains("c_other_head.safetensors: ") && !why.contains("a_good.safetensors: "),
        "{why}"
    );
    assert!(why.contains("d_copy.safetensors: a copy of `") && why.contains("a_good.safetensors` (the same bytes)"), "{why}");
    let empty = temp_dir("calibration-empty");
    std::fs::create_dir_all(&empty).unwrap();
    assert!(refused(RemovalOperator::Mean, &[], Some(std::slice::from_ref(&empty))).starts_with("no frame files (*.safetensors) in "));
    // Mask and zero read no calibration: one given is refused, not ignored.
    assert_eq!(
        refused(RemovalOperator::Null, &[], Some(std::slice::from_ref(&dir))),
        "removal `mask` substitutes nothing a set gives and reads no calibration frames; they are for mean and prototype removal"
    );
    assert!(OnlineAudit::new(planner(), run_with(RemovalOperator::Zero), HashMap::new(), None).unwrap().calibration().is_none());
    let _ = (std::fs::remove_dir_all(dir), std::fs::remove_dir_all(empty));
}
