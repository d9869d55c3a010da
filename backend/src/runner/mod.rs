//! The streaming two-stage audit of a set of frame files, shared by
//! `cadet audit` and the server's runs, so both produce the same records.
//!
//! Frames stream through a pool of workers (one ONNX session each) and are
//! never all held at once: stage 1 keeps only each frame's compact audit
//! (influences and rho, a few numbers per agent) because sigma needs the
//! whole set; stage 2 re-reads each frame, plans its TCM and probe rows, and
//! hands the records to the caller in input order as they complete. With
//! `prototype` removal one more read between the stages takes a bounded
//! sample of the set's queries for the dictionary.
//!
//! Everything the caller sees (progress, records, rejections) arrives in
//! input order, whatever the worker timing: a run repeated on the same files
//! emits the same sequence, which is what lets the server resume a stream.

mod early;
mod figure_frames;
mod online;
mod pool;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use cadet_api::{Phase, RunParams};
use cadet_core::method::influence::FrameAudit;
use cadet_core::method::pcr::score;
use cadet_core::method::pipeline::{FrameInfo, StageOne, SummaryAccumulator, internal_effect, stage_one, stage_two};
use cadet_core::method::stability::{Stability, StabilityMode};
use cadet_core::method::tcm::{DictionarySample, Masking, RemovalOperator, Substitutes};
use cadet_core::openloop::OpenLoopTruth;
use cadet_core::planner::{Fill, Planner, RemovalBatch};
use cadet_core::record::{DictionaryInfo, FrameRecord, NotAudited, Summary};
use cadet_core::stats::ExactSum;

pub use early::{Ablated, EarlyAblation};
pub use figure_frames::FigureFrames;
pub use online::{Calibration, OnlineAudit, OnlineError};
use pool::ordered_pool;

use crate::engine::OnnxPlanner;
use crate::frames::source::{FrameSource, read_bytes, read_frame_source};
use crate::frames::{COPY_COUNTS_TWICE, Contents, Frame, FrameLimits};
use crate::settings::EngineSettings;

/// The frames are the problem, not the engine or the machine: there were
/// none, or none could be audited. Every interface reports this as the
/// user's error in these words (`cadet audit`'s message, the server's
/// `audit_failed`, Python's `FrameError`); any other failure of an audit is
/// the program's.
#[derive(Debug, thiserror::Error)]
pub enum FramesError {
    #[error("listing frame files")]
    Listing(#[source] std::io::Error),
    /// No frame file in the folders or files given (`paths`, as given;
    /// `hint`, where a folder given has subfolders: they are not searched).
    #[error("no frame files (*.safetensors) in {paths}{hint}")]
    NoneFound { paths: String, hint: &'static str },
    #[error("no frame files to audit")]
    NoFiles,
    /// Every frame was rejected; `reasons` are `file: reason`, in input order.
    #[error("no frame could be audited:\n  {}", reasons.join("\n  "))]
    NoneAudited { reasons: Vec<String> },
    /// Calibration frames that cannot be used; `reasons` are `file:
    /// reason`, in input order.
    #[error("{} calibration frame(s) cannot be used:\n  {}", reasons.len(), reasons.join("\n  "))]
    Calibration { reasons: Vec<String> },
}

impl FramesError {
    /// The error of `paths` that list no frame file ([`list_frames`]).
    pub fn none_found(paths: &[PathBuf]) -> Self {
        let has_subfolder = |p: &PathBuf| std::fs::read_dir(p).is_ok_and(|mut entries| entries.any(|e| e.is_ok_and(|e| e.path().is_dir())));
        let hint = if paths.iter().any(has_subfolder) { " (a folder's own files only: its subfolders are not searched)" } else { "" };
        Self::NoneFound { paths: paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "), hint }
    }
}

/// What to compute: the run's parameters (checked) and the frames' size
/// limits.
#[derive(Debug, Clone, Copy)]
pub struct AuditJob {
    pub run: RunParams,
    pub limits: FrameLimits,
}

/// What the caller hears while the audit runs, always in input order.
pub trait Observer {
    /// `done` of `total` frames finished `phase` (called with 0 at each phase start).
    fn progress(&mut self, phase: Phase, done: usize, total: usize);
    /// The record of `sources[index]`; an error stops the audit.
    fn record(&mut self, index: usize, record: &FrameRecord) -> anyhow::Result<()>;
    /// `sources[index]` could not be audited.
    fn rejected(&mut self, index: usize, reason: &str);
}

/// The audit was stopped through its cancel flag (shutdown).
#[derive(Debug, thiserror::Error)]
#[error("the audit was stopped before it finished")]
pub(crate) struct Cancelled;

/// How an audit ended.
#[derive(Debug)]
pub struct Audited {
    pub summary: Summary,
    /// `(index into sources, reason)` of frames that could not be audited.
    pub rejected: Vec<(usize, String)>,
    /// The few records the figures draw.
    pub figure_frames: FigureFrames,
    /// Frames whose stage 1 came from the `ahead` results.
    pub ablated_ahead: usize,
}

/// A frame that could not be audited: `(index into sources, reason)`.
type Rejection = (usize, String);

/// What stage 2 returns of a frame: its record, its open-loop truth, and the
/// time of the TCM call and of the internal-effect call.
type Masked = (FrameRecord, Option<OpenLoopTruth>, (Duration, Duration));

/// What stage 1 keeps of a frame.
pub(crate) struct StageResult {
    first: StageOne,
    environment: String,
    classes: Vec<String>,
    query_sum: Vec<f64>,
    agents: usize,
    contents: Contents,
    elapsed: Duration,
}

/// Audits `sources` with one worker per planner, taking the stage-1 results
/// in `ahead` (computed by an [`EarlyAblation`] for the same job) instead of
/// recomputing them. Frames that fail are reported to the observer and
/// skipped; the audit fails only when no frame can be audited, the observer
/// fails, or `cancel` is set (then with [`Cancelled`]).
pub fn audit_frames(
    sources: &[FrameSource],
    planners: &[OnnxPlanner],
    job: &AuditJob,
    ahead: Option<Ablated>,
    cancel: &AtomicBool,
    observer: &mut dyn Observer,
) -> anyhow::Result<Audited> {
    let Some(probe) = planners.first() else { bail!("no planner to audit with") };
    if sources.is_empty() {
        return Err(FramesError::NoFiles.into());
    }
    let total = sources.len();
    // Results computed ahead (while an upload arrived) count only if they
    // were computed for this job; each is taken once.
    let ahead: Vec<Mutex<Option<Result<StageResult, String>>>> = {
        let mut known = ahead.filter(|a| a.fits(job)).map(|a| a.results).unwrap_or_default();
        (0..total).map(|i| Mutex::new(known.remove(&i))).collect()
    };

    // Stage 1: ablation rows of every frame.
    observer.progress(Phase::Ablation, 0, total);
    let mut stage: Vec<Option<StageResult>> = (0..total).map(|_| None).collect();
    let mut rejected: Vec<Rejection> = Vec::new();
    let mut done = 0;
    let indices: Vec<usize> = (0..total).collect();
    let reused = AtomicUsize::new(0);
    ordered_pool(
        &indices,
        planners,
        cancel,
        |planner, &index| {
            if let Some(result) = ahead[index].lock().unwrap_or_else(PoisonError::into_inner).take() {
                reused.fetch_add(1, Ordering::Relaxed);
                return result;
            }
            ablate(planner, &read_checked(planner, &sources[index], &job.limits)?, job)
        },
        |index, result| {
            done += 1;
            match result {
                Ok(s) => stage[index] = Some(s),
                Err(e) => {
                    observer.rejected(index, &e);
                    rejected.push((index, e));
                }
            }
            observer.progress(Phase::Ablation, done, total);
            Ok(())
        },
    )?;
    if cancel.load(Ordering::Relaxed) {
        return Err(Cancelled.into());
    }
    drop_copies(sources, &mut stage, &job.limits, observer, &mut rejected);

    // Sigma across environments, then PCR flags.
    let mut environments: Vec<String> = Vec::new();
    let mut classes: Vec<String> = Vec::new();
    let intern = |list: &mut Vec<String>, name: &str| {
        list.iter().position(|n| n == name).unwrap_or_else(|| {
            list.push(name.to_string());
            list.len() - 1
        })
    };
    for s in stage.iter_mut().flatten() {
        s.first.audit.environment = intern(&mut environments, &s.environment);
        for (a, class) in s.first.audit.agents.iter_mut().zip(&s.classes) {
            a.group = intern(&mut classes, class);
        }
    }
    let mut firsts: Vec<StageOne> = Vec::new();
    let mut valid: Vec<(usize, usize)> = Vec::new(); // (index into sources, index into firsts)
    for (i, s) in stage.iter().enumerate() {
        if let Some(s) = s {
            valid.push((i, firsts.len()));
            firsts.push(s.first.clone());
        }
    }
    if firsts.is_empty() {
        return Err(none_audited(sources, &mut rejected));
    }
    let mut audits: Vec<FrameAudit> = firsts.iter().map(|f| f.audit.clone()).collect();
    let stability = match job.run.stability() {
        StabilityMode::Class => Stability::estimate(&audits, classes.len(), environments.len()),
        // `rerender` never gets here: RunParams refuses it for recorded frames.
        StabilityMode::None | StabilityMode::Rerender => Stability::none(classes.len()),
    };
    score(&mut audits, &job.run.params(), &stability);
    for (f, a) in firsts.iter_mut().zip(audits) {
        f.audit = a;
    }
    // Stage 2: TCM and probe rows, records handed over in input order
    // (the dictionary of prototype removal is read first, a phase of its own).
    let dim = stage.iter().flatten().map(|s| s.query_sum.len()).max().unwrap_or(0);
    let mut substitutes = mean_query(stage.iter().flatten().map(|s| (s.query_sum.as_slice(), s.agents)), dim);
    let mut dictionary = None;
    if job.run.removal() == RemovalOperator::Prototype {
        let audited: Vec<usize> = valid.iter().map(|&(source, _)| source).collect();
        let (prototypes, info, unread) = prototype_dictionary(planners, sources, &audited, &job.limits, cancel, substitutes.dim, observer)?;
        substitutes.prototypes = prototypes;
        dictionary = Some(info);
        // A frame the pass could not read again is rejected now: audited
        // with a dictionary that left it out, a rerun could differ.
        if !unread.is_empty() {
            for (source, e) in unread {
                observer.rejected(source, &e);
                rejected.push((source, e));
                valid.retain(|&(s, _)| s != source);
            }
            if valid.is_empty() {
                return Err(none_audited(sources, &mut rejected));
            }
        }
    }
    observer.progress(Phase::Masking, 0, valid.len());
    let masking = Masking { operator: job.run.removal(), substitutes: &substitutes };
    let mut summary = SummaryAccumulator::new(job.run.params(), job.run.min_score(), job.run.stability())
        .with_reach(job.run.reach())
        .with_removal(job.run.removal());
    let mut figure_frames = FigureFrames::default();
    let mut stage_two_time = Duration::ZERO;
    let mut internal_time = Duration::ZERO;
    let mut done = 0;
    let valid_total = valid.len();
    ordered_pool(
        &valid,
        planners,
        cancel,
        |planner, &(source, audit)| {
            let frame = read_checked(planner, &sources[source], &job.limits)?;
            let first = &firsts[audit];
            let started = Instant::now();
            let mut record = stage_two(planner, &frame, first, &job.run.params(), &masking).map_err(|e| e.to_string())?;
            let elapsed = started.elapsed();
            let started = Instant::now();
            if job.run.internal() {
                internal_effect(planner, &frame, first, &mut record, &masking).map_err(|e| e.to_string())?;
            }
            let internal = started.elapsed();
            Ok((record, frame.truth, (elapsed, internal)))
        },
        |k, result: Result<Masked, String>| {
            done += 1;
            let source = valid[k].0;
            match result {
                Ok((record, truth, (elapsed, internal))) => {
                    stage_two_time += elapsed;
                    internal_time += internal;
                    summary.add(&record, truth.as_ref());
                    figure_frames.offer(&record);
                    observer.record(source, &record)?;
                }
                Err(e) => {
                    observer.rejected(source, &e);
                    rejected.push((source, e));
                }
            }
            observer.progress(Phase::Masking, done, valid_total);
            Ok(())
        },
    )?;
    if cancel.load(Ordering::Relaxed) {
        return Err(Cancelled.into());
    }

    let mut summary = summary.finish();
    if summary.frames == 0 {
        // Every frame failed in stage 2: a summary of none would be numbers
        // of nothing (CSI-rho 1, influences 0), as when stage 1 fails them all.
        return Err(none_audited(sources, &mut rejected));
    }
    summary.dictionary = dictionary;
    let stage_one_time: Duration = stage.iter().flatten().map(|s| s.elapsed).sum();
    summary.audit_ms_per_frame = Some((stage_one_time + stage_two_time).as_secs_f64() * 1e3 / summary.frames as f64);
    summary.internal_ms_per_frame = job.run.internal().then(|| internal_time.as_secs_f64() * 1e3 / summary.frames as f64);
    let audited: Vec<&FrameSource> = valid.iter().map(|(i, _)| &sources[*i]).collect();
    summary.plan_ms_single = single_plan_ms(probe, &audited, &job.limits);
    rejected.sort_by_key(|(i, _)| *i);
    summary.frames_not_audited =
        rejected.iter().map(|(i, e)| NotAudited { file: sources[*i].name.display().to_string(), reason: e.clone() }).collect();
    Ok(Audited { summary, rejected, figure_frames, ablated_ahead: reused.into_inner() })
}

/// Drops from stage 1 each file with the bytes of an earlier one, as not
/// audited: it is that frame again, and audited twice it would count twice.
/// The first in input order is kept. (A path named twice is listed once
/// already: [`crate::frames::list_frames`].)
fn drop_copies(
    sources: &[FrameSource],
    stage: &mut [Option<StageResult>],
    limits: &FrameLimits,
    observer: &mut dyn Observer,
    rejected: &mut Vec<Rejection>,
) {
    let mut copies = Copies::default();
    for (index, slot) in stage.iter_mut().enumerate() {
        let Some(contents) = slot.as_ref().map(|s| s.contents) else { continue };
        if let Some(reason) = copies.check(sources, index, contents, limits) {
            observer.rejected(index, &reason);
            rejected.push((index, reason));
            *slot = None;
        }
    }
}

/// The frame files of a set seen so far, by their bytes in short: finds a
/// file that is a copy of an earlier one.
#[derive(Debug, Default)]
struct Copies {
    kept: std::collections::HashMap<Contents, Vec<usize>>,
}

impl Copies {
    /// Why `sources[index]`, of `contents`, is not audited when it is a copy
    /// of an earlier file checked here; notes it as kept otherwise. Equal in
    /// short, files are compared whole; one that cannot be read again is no
    /// copy here (it is read again later, and fails there with its reason).
    fn check(&mut self, sources: &[FrameSource], index: usize, contents: Contents, limits: &FrameLimits) -> Option<String> {
        let earlier = self.kept.entry(contents).or_default();
        let same = |first: &&usize| matches!((read_bytes(&sources[**first], limits), read_bytes(&sources[index], limits)), (Ok(a), Ok(b)) if a == b);
        if let Some(&first) = earlier.iter().find(same) {
            return Some(format!("a copy of `{}` (the same bytes): {COPY_COUNTS_TWICE}", sources[first].name.display()));
        }
        earlier.push(index);
        None
    }
}

/// The error of a set none of whose frames could be audited: every
/// rejection, `file: reason`, in input order.
fn none_audited(sources: &[FrameSource], rejected: &mut [Rejection]) -> anyhow::Error {
    rejected.sort_by_key(|(i, _)| *i);
    let reasons = rejected.iter().map(|(i, e)| format!("{}: {e}", sources[*i].name.display())).collect();
    FramesError::NoneAudited { reasons }.into()
}

/// Stage 1 of one frame: its ablation rows, scored, and what sigma and the
/// mean query need of it.
pub(crate) fn ablate(planner: &OnnxPlanner, frame: &Frame, job: &AuditJob) -> Result<StageResult, String> {
    // The mean query exists only after stage 1; an operator one frame can
    // remove with (the one-frame rule) is known now, so stage 1 can carry
    // the base CSI-rho deletion.
    let no_substitutes = Substitutes { dim: planner.query_dim(), mean: Vec::new(), prototypes: Vec::new() };
    let masking = job.run.removal().check_one_frame().ok().map(|operator| Masking { operator, substitutes: &no_substitutes });
    // The cost measured is the audit's (planner calls and scoring), not file IO.
    let started = Instant::now();
    let first = stage_one(planner, frame, &job.run.physics(), &job.run.params(), job.run.min_score(), masking.as_ref())
        .map_err(|e| format!("{e}"))?;
    let elapsed = started.elapsed();
    let mut queries = Vec::new();
    planner.queries(frame, &mut queries);
    let query_sum = query_sum(&queries, planner.query_dim().max(1));
    let classes = (0..frame.agents.len()).map(|i| frame.class_name(i).to_string()).collect();
    Ok(StageResult {
        first,
        environment: frame.environment.clone(),
        classes,
        query_sum,
        agents: frame.agents.len(),
        contents: frame.contents,
        elapsed,
    })
}

/// Reads a frame file and validates it against the limits and the planner.
pub fn read_checked(planner: &OnnxPlanner, source: &FrameSource, limits: &FrameLimits) -> Result<Frame, String> {
    let frame =
        read_frame_source(source, limits).map_err(|problems| problems.iter().map(ToString::to_string).collect::<Vec<_>>().join("; "))?;
    planner.check_frame(&frame)?;
    Ok(frame)
}

/// Loads `count` sessions of one head (at least one).
pub fn load_planners(model: &Path, engine: &EngineSettings, count: usize) -> anyhow::Result<Vec<OnnxPlanner>> {
    (0..count.max(1)).map(|_| OnnxPlanner::load(model, engine).with_context(|| format!("loading {}", model.display()))).collect()
}

/// The sum of a frame's agent queries (row-major, `dim` wide).
fn query_sum(queries: &[f64], dim: usize) -> Vec<f64> {
    let mut sum = vec![0.0; dim];
    for row in queries.chunks_exact(dim) {
        for (s, v) in sum.iter_mut().zip(row) {
            *s += v;
        }
    }
    sum
}

/// The mean agent query over a set (for `--removal mean`), from each
/// frame's query sum and agent count. The frame sums are added exactly, so
/// the same files give the same bits in any order (the batch audit's input
/// order, the online audit's calibration order).
fn mean_query<'a>(frames: impl Iterator<Item = (&'a [f64], usize)>, dim: usize) -> Substitutes {
    let mut sums = vec![ExactSum::default(); dim];
    let mut count = 0usize;
    for (sum, agents) in frames {
        for (total, v) in sums.iter_mut().zip(sum) {
            total.add(*v);
        }
        count += agents;
    }
    let mean: Vec<f64> = sums.iter().map(|s| if count > 0 { s.value() / count as f64 } else { 0.0 }).collect();
    Substitutes { dim, mean: mean.clone(), prototypes: vec![mean] }
}

/// The prototype dictionary of `--removal prototype` (Eq. 13's
/// backdoor-style variant): k-means over a [`DictionarySample`] of the
/// audited frames' agent queries (every agent's, as the mean is taken over,
/// those below the minimum score included: they are in the scenes the head
/// sees), the same for the same files in any order and with any number of
/// workers. Stage 1 keeps no queries (its memory stays flat in the number
/// of frames), so the frames are read once more here. Returns the
/// prototypes, what they were fitted on, and the frames that could not be
/// read again.
fn prototype_dictionary(
    planners: &[OnnxPlanner],
    sources: &[FrameSource],
    audited: &[usize],
    limits: &FrameLimits,
    cancel: &AtomicBool,
    dim: usize,
    observer: &mut dyn Observer,
) -> anyhow::Result<(Vec<Vec<f64>>, DictionaryInfo, Vec<Rejection>)> {
    let mut sample = DictionarySample::new(dim);
    let mut unread = Vec::new();
    observer.progress(Phase::Dictionary, 0, audited.len());
    ordered_pool(
        audited,
        planners,
        cancel,
        |planner, &source| {
            let frame = read_checked(planner, &sources[source], limits)?;
            let mut queries = Vec::new();
            planner.queries(&frame, &mut queries);
            Ok(queries)
        },
        |k, queries| {
            match queries {
                Ok(queries) => sample.offer(&queries),
                Err(e) => unread.push((audited[k], e)),
            }
            observer.progress(Phase::Dictionary, k + 1, audited.len());
            Ok(())
        },
    )?;
    if cancel.load(Ordering::Relaxed) {
        return Err(Cancelled.into());
    }
    let (queries, queries_offered) = (sample.len(), sample.offered());
    let prototypes = sample.fit().prototypes;
    let info = DictionaryInfo { prototypes: prototypes.len(), queries, queries_offered };
    Ok((prototypes, info, unread))
}

/// One full-scene, batch-1 call on each of up to 15 frames (each read fresh,
/// as the audit's own calls meet them), median in milliseconds: the cost the
/// per-frame audit is compared with.
fn single_plan_ms(planner: &OnnxPlanner, sources: &[&FrameSource], limits: &FrameLimits) -> Option<f64> {
    let mut samples: Vec<f64> = sources
        .iter()
        .take(15)
        .filter_map(|source| {
            let frame = read_frame_source(source, limits).ok()?;
            let mut batch = RemovalBatch::new(frame.agents.len());
            batch.push_with(Fill::Drop, |_| false);
            let t = Instant::now();
            planner.plan_batch(&frame, &batch).ok()?;
            Some(t.elapsed().as_secs_f64() * 1e3)
        })
        .collect();
    samples.sort_by(f64::total_cmp);
    samples.get(samples.len() / 2).copied()
}

/// What a frame's audit says when it panicked: a bug, with the panic's own
/// words so a report can name it (the thread's message went to stderr only).
pub(crate) fn panicked(payload: &(dyn std::any::Any + Send)) -> String {
    let what = payload.downcast_ref::<&str>().copied().or_else(|| payload.downcast_ref::<String>().map(String::as_str));
    format!("internal error while auditing this frame (a bug in CADET; please report it): {}", what.unwrap_or("no message"))
}
