//! The streaming auditor as a library: stage-1 results computed ahead of a
//! run (as the server does while an upload arrives) are taken over exactly,
//! and only when they were computed for the run's parameters.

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
use cadet_server::runner::{Ablated, AuditJob, Audited, EarlyAblation, Observer, audit_frames, load_planners, read_checked};
use cadet_server::settings::{Device, EngineSettings};

use crate::{planted_frames, repo};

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
