//! The streaming two-stage audit of a set of frame files, shared by
//! `cadet audit` and the server's runs, so both produce the same records.
//!
//! Frames stream through a pool of workers (one ONNX session each) and are
//! never all held at once: stage 1 keeps only each frame's compact audit
//! (influences and rho, a few numbers per agent) because sigma needs the
//! whole set; stage 2 re-reads each frame, plans its TCM and probe rows, and
//! hands the records to the caller in input order as they complete.
//!
//! Everything the caller sees (progress, records, rejections) arrives in
//! input order, whatever the worker timing: a run repeated on the same files
//! emits the same sequence, which is what lets the server resume a stream.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError, mpsc};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use cadet_core::AuditParams;
use cadet_core::method::influence::FrameAudit;
use cadet_core::method::pcr::score;
use cadet_core::method::physics::PhysicsParams;
use cadet_core::method::pipeline::{FrameInfo, StageOne, SummaryAccumulator, internal_effect, stage_one, stage_two};
use cadet_core::method::stability::Stability;
use cadet_core::method::tcm::{Masking, RemovalOperator, Substitutes};
use cadet_core::openloop::OpenLoopTruth;
use cadet_core::planner::{Fill, Planner, RemovalBatch};
use cadet_core::record::{FrameRecord, Summary};

use crate::engine::OnnxPlanner;
use crate::frames::{Frame, FrameLimits, Problem, parse_frame};

/// A frame file to audit: read from `path` (or the byte `range` of it),
/// named `name` (its stem is the frame id when the file's metadata has
/// none). The CLI passes the same path twice; the server keeps a run's
/// uploads in one file under a generated name and the client's file name
/// here, so both give the same records.
#[derive(Debug, Clone)]
pub struct FrameSource {
    pub path: PathBuf,
    pub name: PathBuf,
    /// `(offset, length)` in bytes, when `path` holds more than this frame.
    pub range: Option<(u64, u64)>,
}

impl FrameSource {
    pub fn at(path: PathBuf) -> Self {
        Self { name: path.clone(), path, range: None }
    }
}

/// What to compute, validated by the caller.
#[derive(Debug, Clone, Copy)]
pub struct AuditJob {
    pub params: AuditParams,
    pub removal: RemovalOperator,
    /// Run the internal-effect diagnostic (one more call per flagged frame).
    pub internal: bool,
    pub limits: FrameLimits,
}

impl AuditJob {
    /// The streaming audit keeps no per-query dictionary, so the prototype
    /// operator (k-means over every query of the set) is not available.
    pub fn check(&self) -> anyhow::Result<()> {
        if self.removal == RemovalOperator::Prototype {
            bail!(
                "removal `prototype` needs a dictionary over every query of the set, which the streaming audit does not keep; use mask, zero or mean"
            );
        }
        Ok(())
    }
}

/// The two passes over the frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Every frame under all its single-agent ablation masks.
    Ablation,
    /// Every frame under its TCM and probe masks; records come out here.
    Masking,
}

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Phase::Ablation => "ablation",
            Phase::Masking => "masking",
        }
    }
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
pub struct Cancelled;

/// How an audit ended.
#[derive(Debug)]
pub struct Audited {
    pub summary: Summary,
    /// `(index into sources, reason)` of frames that could not be audited.
    pub rejected: Vec<(usize, String)>,
    /// The few records the figures draw.
    pub picks: Picks,
    /// Frames whose stage 1 came from the `ahead` results.
    pub ablated_ahead: usize,
}

#[allow(clippy::disallowed_methods)] // the binary times things; the core never does
fn now() -> Instant {
    Instant::now()
}

/// What stage 2 returns of a frame: its record, its open-loop truth, and the
/// time of the TCM call and of the internal-effect call.
type Masked = (FrameRecord, Option<OpenLoopTruth>, (Duration, Duration));

/// What stage 1 keeps of a frame.
struct StageResult {
    first: StageOne,
    environment: String,
    classes: Vec<String>,
    query_sum: Vec<f64>,
    agents: usize,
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
    job.check()?;
    let Some(probe) = planners.first() else { bail!("no planner to audit with") };
    if sources.is_empty() {
        bail!("no frame files to audit");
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
    let mut rejected: Vec<(usize, String)> = Vec::new();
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
        bail!(
            "no frame could be audited:\n  {}",
            rejected.iter().map(|(i, e)| format!("{}: {e}", sources[*i].name.display())).collect::<Vec<_>>().join("\n  ")
        );
    }
    let mut audits: Vec<FrameAudit> = firsts.iter().map(|f| f.audit.clone()).collect();
    let stability = Stability::estimate(&audits, classes.len(), environments.len());
    score(&mut audits, &job.params, &stability);
    for (f, a) in firsts.iter_mut().zip(audits) {
        f.audit = a;
    }
    let substitutes = mean_query(&stage);
    let masking = Masking { operator: job.removal, substitutes: &substitutes };

    // Stage 2: TCM and probe rows, records handed over in input order.
    observer.progress(Phase::Masking, 0, valid.len());
    let mut summary = SummaryAccumulator::new(job.params);
    let mut picks = Picks::default();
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
            let started = now();
            let mut record = stage_two(planner, &frame, first, &job.params, &masking).map_err(|e| e.to_string())?;
            let elapsed = started.elapsed();
            let started = now();
            if job.internal {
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
                    picks.offer(&record);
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
    let stage_one_time: Duration = stage.iter().flatten().map(|s| s.elapsed).sum();
    if summary.frames > 0 {
        summary.audit_ms_per_frame = Some((stage_one_time + stage_two_time).as_secs_f64() * 1e3 / summary.frames as f64);
        summary.internal_ms_per_frame = job.internal.then(|| internal_time.as_secs_f64() * 1e3 / summary.frames as f64);
    }
    let audited: Vec<&FrameSource> = valid.iter().map(|(i, _)| &sources[*i]).collect();
    summary.plan_ms_single = single_plan_ms(probe, &audited, &job.limits);
    rejected.sort_by_key(|(i, _)| *i);
    Ok(Audited { summary, rejected, picks, ablated_ahead: reused.into_inner() })
}

/// Stage 1 of one frame: its ablation rows, scored, and what sigma and the
/// mean query need of it.
fn ablate(planner: &OnnxPlanner, frame: &Frame, job: &AuditJob) -> Result<StageResult, String> {
    // The mean query exists only after stage 1; the other operators are
    // known now, so stage 1 can carry the base CSI-rho deletion.
    let no_substitutes = Substitutes { dim: planner.query_dim(), mean: Vec::new(), prototypes: Vec::new() };
    let masking = (job.removal != RemovalOperator::Mean).then_some(Masking { operator: job.removal, substitutes: &no_substitutes });
    // The cost measured is the audit's (planner calls and scoring), not file IO.
    let started = now();
    let first = stage_one(planner, frame, &PhysicsParams::default(), &job.params, masking.as_ref()).map_err(|e| format!("{e}"))?;
    let elapsed = started.elapsed();
    let mut queries = Vec::new();
    planner.queries(frame, &mut queries);
    let dim = planner.query_dim().max(1);
    let mut query_sum = vec![0.0; dim];
    for row in queries.chunks_exact(dim) {
        for (s, v) in query_sum.iter_mut().zip(row) {
            *s += v;
        }
    }
    let classes = (0..frame.agents.len()).map(|i| frame.class_name(i).to_string()).collect();
    Ok(StageResult { first, environment: frame.environment.clone(), classes, query_sum, agents: frame.agents.len(), elapsed })
}

/// Stage-1 results computed ahead of a run, by index into its sources, and
/// the parameters they were computed with.
#[derive(Default)]
pub struct Ablated {
    computed_for: Option<(AuditParams, RemovalOperator)>,
    results: HashMap<usize, Result<StageResult, String>>,
}

impl std::fmt::Debug for Ablated {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ablated").field("computed_for", &self.computed_for).field("frames", &self.results.len()).finish()
    }
}

impl Ablated {
    /// How many frames are done.
    pub fn len(&self) -> usize {
        self.results.len()
    }

    pub fn is_empty(&self) -> bool {
        self.results.is_empty()
    }

    /// Stage 1 depends on rho_lo and the removal operator only, but any
    /// change of parameters voids the results: a narrower test would have
    /// to follow every change of `stage_one`.
    fn fits(&self, job: &AuditJob) -> bool {
        self.computed_for == Some((job.params, job.removal))
    }
}

/// What an early worker hands back: its planner and `(index, result)` per frame.
type EarlyWorker = (OnnxPlanner, Vec<(usize, Result<StageResult, String>)>);

/// Stage 1 run on frames as they arrive, before the run that needs it
/// exists: the server feeds it each checked frame of an upload, so the
/// ablation passes overlap the upload. It is best effort: a frame offered
/// while its queue is full is declined and left to the run's own stage 1,
/// so the upload never waits for it and memory stays bounded.
#[derive(Debug)]
pub struct EarlyAblation {
    job: AuditJob,
    tx: mpsc::Sender<(usize, Frame, usize)>,
    /// Bytes of the frames offered and not yet ablated.
    queued: Arc<AtomicUsize>,
    queue_bytes: usize,
    workers: Vec<std::thread::JoinHandle<EarlyWorker>>,
}

impl EarlyAblation {
    /// One thread per planner, for `job`; at most `queue_bytes` of frames
    /// wait (counted by their file size; one larger frame may wait alone).
    pub fn start(planners: Vec<OnnxPlanner>, job: AuditJob, queue_bytes: usize) -> Self {
        let (tx, rx) = mpsc::channel::<(usize, Frame, usize)>();
        let rx = Arc::new(Mutex::new(rx));
        let queued = Arc::new(AtomicUsize::new(0));
        let workers = planners
            .into_iter()
            .map(|planner| {
                let (rx, queued) = (Arc::clone(&rx), Arc::clone(&queued));
                std::thread::spawn(move || {
                    let mut done = Vec::new();
                    loop {
                        let next = rx.lock().unwrap_or_else(PoisonError::into_inner).recv();
                        let Ok((index, frame, bytes)) = next else { break };
                        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| ablate(&planner, &frame, &job)))
                            .unwrap_or_else(|_| Err("internal error while auditing this frame".to_string()));
                        queued.fetch_sub(bytes, Ordering::AcqRel);
                        done.push((index, result));
                    }
                    (planner, done)
                })
            })
            .collect();
        Self { job, tx, queued, queue_bytes, workers }
    }

    /// Offers `sources[index]` (already checked against the planner, `bytes`
    /// long as a file); false when it is declined because the queue is full.
    pub fn offer(&self, index: usize, frame: Frame, bytes: usize) -> bool {
        let waiting = self.queued.load(Ordering::Acquire);
        if waiting > 0 && waiting + bytes > self.queue_bytes {
            return false;
        }
        self.queued.fetch_add(bytes, Ordering::AcqRel);
        self.tx.send((index, frame, bytes)).is_ok()
    }

    /// Waits for the frames taken so far, adds their results to `into` and
    /// gives the planners back. Results for another job than `into`'s
    /// replace them (an empty `into` takes this job).
    pub fn finish(self, into: &mut Ablated) -> Vec<OnnxPlanner> {
        drop(self.tx);
        let key = (self.job.params, self.job.removal);
        if into.computed_for != Some(key) {
            *into = Ablated { computed_for: Some(key), results: HashMap::new() };
        }
        let mut planners = Vec::new();
        for worker in self.workers {
            // A worker's panics are caught per frame; one that still died
            // loses its planner and its results, which the run recomputes.
            if let Ok((planner, done)) = worker.join() {
                planners.push(planner);
                into.results.extend(done);
            }
        }
        planners
    }
}

/// Reads a frame file and validates it against the limits and the planner.
pub fn read_checked(planner: &OnnxPlanner, source: &FrameSource, limits: &FrameLimits) -> Result<Frame, String> {
    let frame = read_source(source, limits).map_err(|problems| problems.iter().map(ToString::to_string).collect::<Vec<_>>().join("; "))?;
    planner.check_frame(&frame)?;
    Ok(frame)
}

fn read_source(source: &FrameSource, limits: &FrameLimits) -> Result<Frame, Vec<Problem>> {
    parse_frame(&read_bytes(source, limits)?, &source.name, limits)
}

/// The bytes of a frame file (or of its range), at most the limits' file size.
pub fn read_bytes(source: &FrameSource, limits: &FrameLimits) -> Result<Vec<u8>, Vec<Problem>> {
    let unreadable = |e: std::io::Error| vec![Problem::Unreadable(e.to_string())];
    let too_large = |bytes| vec![Problem::TooLarge { bytes, limit: limits.max_file_bytes }];
    let bytes = match source.range {
        None => {
            let size = std::fs::metadata(&source.path).map_err(unreadable)?.len();
            if size > limits.max_file_bytes {
                return Err(too_large(size));
            }
            std::fs::read(&source.path).map_err(unreadable)?
        }
        Some((offset, length)) => {
            use std::io::{Read, Seek, SeekFrom};
            if length > limits.max_file_bytes {
                return Err(too_large(length));
            }
            let mut file = std::fs::File::open(&source.path).map_err(unreadable)?;
            file.seek(SeekFrom::Start(offset)).map_err(unreadable)?;
            let mut bytes = vec![0; usize::try_from(length).map_err(|_| too_large(length))?];
            file.read_exact(&mut bytes).map_err(unreadable)?;
            bytes
        }
    };
    Ok(bytes)
}

/// Loads `count` sessions of one head (at least one).
pub fn load_planners(model: &Path, engine: &crate::engine::EngineSettings, count: usize) -> anyhow::Result<Vec<OnnxPlanner>> {
    (0..count.max(1)).map(|_| OnnxPlanner::load(model, engine).with_context(|| format!("loading {}", model.display()))).collect()
}

/// The mean agent query over the set (for `--removal mean`).
fn mean_query(stage: &[Option<StageResult>]) -> Substitutes {
    let dim = stage.iter().flatten().map(|s| s.query_sum.len()).max().unwrap_or(0);
    let mut mean = vec![0.0; dim];
    let mut count = 0usize;
    for s in stage.iter().flatten() {
        for (m, v) in mean.iter_mut().zip(&s.query_sum) {
            *m += v;
        }
        count += s.agents;
    }
    if count > 0 {
        for m in &mut mean {
            *m /= count as f64;
        }
    }
    Substitutes { dim, mean: mean.clone(), prototypes: vec![mean] }
}

/// Runs `work` over `items` on one thread per planner and hands each result
/// to `done` in input order (a bounded reorder buffer keeps memory flat).
/// Workers take no new item once `cancel` is set; an error from `done` stops
/// the pool the same way and is returned.
fn ordered_pool<T, R, W, D>(items: &[T], planners: &[OnnxPlanner], cancel: &AtomicBool, work: W, mut done: D) -> anyhow::Result<()>
where
    T: Sync,
    R: Send,
    W: Fn(&OnnxPlanner, &T) -> Result<R, String> + Sync,
    D: FnMut(usize, Result<R, String>) -> anyhow::Result<()>,
{
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let workers = planners.len().min(items.len()).max(1);
    let (tx, rx) = mpsc::sync_channel::<(usize, Result<R, String>)>(workers * 4);
    let mut failure = None;
    std::thread::scope(|scope| {
        for planner in &planners[..workers] {
            let tx = tx.clone();
            let (next, work, stop) = (&next, &work, &stop);
            scope.spawn(move || {
                while !cancel.load(Ordering::Relaxed) && !stop.load(Ordering::Relaxed) {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(item) = items.get(i) else { break };
                    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| work(planner, item)))
                        .unwrap_or_else(|_| Err("internal error while auditing this frame".to_string()));
                    if tx.send((i, result)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let mut pending = BTreeMap::new();
        let mut expected = 0;
        for (i, r) in rx {
            if failure.is_some() {
                continue; // drain so the workers can finish
            }
            pending.insert(i, r);
            while let Some(r) = pending.remove(&expected) {
                if let Err(e) = done(expected, r) {
                    stop.store(true, Ordering::Relaxed);
                    failure = Some(e);
                    break;
                }
                expected += 1;
            }
        }
    });
    failure.map_or(Ok(()), Err)
}

/// One full-scene, batch-1 call on each of up to 15 frames (each read fresh,
/// as the audit's own calls meet them), median in milliseconds: the cost the
/// per-frame audit is compared with.
fn single_plan_ms(planner: &OnnxPlanner, sources: &[&FrameSource], limits: &FrameLimits) -> Option<f64> {
    let mut samples: Vec<f64> = sources
        .iter()
        .take(15)
        .filter_map(|source| {
            let frame = read_source(source, limits).ok()?;
            let mut batch = RemovalBatch::new(frame.agents.len());
            batch.push_with(Fill::Drop, |_| false);
            let t = now();
            planner.plan_batch(&frame, &batch).ok()?;
            Some(t.elapsed().as_secs_f64() * 1e3)
        })
        .collect();
    samples.sort_by(f64::total_cmp);
    samples.get(samples.len() / 2).copied()
}

/// The few records the figures draw, kept while streaming.
#[derive(Debug, Default)]
pub struct Picks {
    affected: Vec<(f64, FrameRecord)>,
    disagreeing: Vec<(f64, FrameRecord)>,
}

const PICKS: usize = 3;

impl Picks {
    fn offer(&mut self, record: &FrameRecord) {
        let change = record.plan_base.last().zip(record.plan_tcm.last()).map_or(0.0, |(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]));
        let disagreement = record.agents.iter().filter(|a| a.flagged != a.flagged_influence_only).count() as f64;
        if record.agents.iter().any(|a| a.flagged) {
            keep_top(&mut self.affected, change, record);
        }
        if disagreement > 0.0 {
            keep_top(&mut self.disagreeing, disagreement, record);
        }
    }
    /// The flagged frames whose plan TCM moved most.
    pub fn affected(&self) -> Vec<FrameRecord> {
        self.affected.iter().map(|(_, r)| r.clone()).collect()
    }
    /// The frames where PCR and influence-only disagree most.
    pub fn disagreeing(&self) -> Vec<FrameRecord> {
        self.disagreeing.iter().map(|(_, r)| r.clone()).collect()
    }
}

fn keep_top(list: &mut Vec<(f64, FrameRecord)>, key: f64, record: &FrameRecord) {
    if list.len() < PICKS || list.last().is_some_and(|(k, _)| key > *k) {
        list.push((key, record.clone()));
        list.sort_by(|a, b| b.0.total_cmp(&a.0));
        list.truncate(PICKS);
    }
}
