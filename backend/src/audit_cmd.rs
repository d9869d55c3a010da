//! `cadet audit`: audits an ONNX planning head over a directory of frame
//! files and writes audit.jsonl, summary.json, summary.md and figures.
//!
//! Frames stream through a pool of workers (one ONNX session each) and are
//! never all held at once: stage 1 keeps only each frame's compact audit
//! (influences and rho, a few numbers per agent) because sigma needs the
//! whole set; stage 2 re-reads each frame, plans its TCM and probe rows, and
//! the records are written in input order as they complete.

use std::collections::BTreeMap;
use std::io::{BufWriter, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use cadet_core::AuditParams;
use cadet_core::audit::{FrameAudit, Stability, score};
use cadet_core::openloop::OpenLoopTruth;
use cadet_core::physics::PhysicsParams;
use cadet_core::pipeline::{StageOne, SummaryAccumulator, internal_effect, stage_one, stage_two};
use cadet_core::planner::{Fill, Planner, RemovalBatch};
use cadet_core::record::{FrameRecord, Summary};
use cadet_core::tcm::{Masking, RemovalOperator, Substitutes};

use crate::engine::{EngineSettings, OnnxPlanner};
use crate::frames::{Frame, FrameLimits, list_frames, read_frame};

/// Validated `cadet audit` settings.
#[derive(Debug, Clone)]
pub struct AuditSettings {
    pub model: PathBuf,
    pub frames: Vec<PathBuf>,
    pub out: Option<PathBuf>,
    pub params: AuditParams,
    pub removal: RemovalOperator,
    pub engine: EngineSettings,
    pub workers: usize,
    pub quiet: bool,
    /// Run the internal-effect diagnostic (one more call per flagged frame).
    pub internal: bool,
}

/// How a run ended.
#[derive(Debug)]
pub struct AuditOutcome {
    pub summary: Summary,
    /// Frames that could not be audited, with the reason.
    pub rejected: Vec<(PathBuf, String)>,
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

pub fn run(settings: &AuditSettings) -> anyhow::Result<AuditOutcome> {
    let files = list_frames(&settings.frames).context("listing frame files")?;
    if files.is_empty() {
        bail!(
            "no frame files (*.safetensors) in {}",
            settings.frames.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
        );
    }
    // Load once up front so a model that does not fit fails before any work.
    let probe = OnnxPlanner::load(&settings.model, &settings.engine)?;
    if settings.removal == RemovalOperator::Prototype {
        bail!(
            "--removal prototype needs a dictionary over every query of the set, which the streaming audit does not keep; use mask, zero or mean"
        );
    }
    let workers = settings.workers.clamp(1, files.len());
    let physics = PhysicsParams::default();
    let limits = FrameLimits::default();
    let progress = Progress::new(!settings.quiet && std::io::stderr().is_terminal(), files.len());

    // The mean query exists only after stage 1; the other operators are
    // known now, so stage 1 can carry the base CSI-rho deletion.
    let early = Substitutes { dim: probe.query_dim(), mean: Vec::new(), prototypes: Vec::new() };
    let early_masking = (settings.removal != RemovalOperator::Mean).then_some(Masking { operator: settings.removal, substitutes: &early });

    // Stage 1: ablation rows of every frame.
    progress.phase("ablation");
    let mut stage: Vec<Option<StageResult>> = (0..files.len()).map(|_| None).collect();
    let mut rejected: Vec<(PathBuf, String)> = Vec::new();
    let mut first_planner = Some(probe);
    let planners = load_planners(settings, workers, &mut first_planner)?;
    ordered_pool(
        &files,
        &planners,
        |planner, path| {
            let frame = read_checked(planner, path, &limits)?;
            // The cost measured is the audit's (planner calls and scoring), not file IO.
            let started = now();
            let first = stage_one(planner, &frame, &physics, &settings.params, early_masking.as_ref()).map_err(|e| format!("{e}"))?;
            let elapsed = started.elapsed();
            let mut queries = Vec::new();
            planner.queries(&frame, &mut queries);
            let dim = planner.query_dim().max(1);
            let mut query_sum = vec![0.0; dim];
            for row in queries.chunks_exact(dim) {
                for (s, v) in query_sum.iter_mut().zip(row) {
                    *s += v;
                }
            }
            let classes = (0..frame.agents.len()).map(|i| cadet_core::pipeline::FrameInfo::class_name(&frame, i).to_string()).collect();
            Ok(StageResult { first, environment: frame.environment.clone(), classes, query_sum, agents: frame.agents.len(), elapsed })
        },
        |index, result| {
            progress.tick();
            match result {
                Ok(s) => stage[index] = Some(s),
                Err(e) => rejected.push((files[index].clone(), e)),
            }
        },
    );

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
    let mut index_of: Vec<Option<usize>> = vec![None; files.len()];
    for (i, s) in stage.iter().enumerate() {
        if let Some(s) = s {
            index_of[i] = Some(firsts.len());
            firsts.push(s.first.clone());
        }
    }
    if firsts.is_empty() {
        bail!(
            "no frame could be audited:\n  {}",
            rejected.iter().map(|(p, e)| format!("{}: {e}", p.display())).collect::<Vec<_>>().join("\n  ")
        );
    }
    let mut audits: Vec<FrameAudit> = firsts.iter().map(|f| f.audit.clone()).collect();
    let stability = Stability::estimate(&audits, classes.len(), environments.len());
    score(&mut audits, &settings.params, &stability);
    for (f, a) in firsts.iter_mut().zip(audits) {
        f.audit = a;
    }
    let substitutes = mean_query(&stage);
    let masking = Masking { operator: settings.removal, substitutes: &substitutes };

    // Stage 2: TCM and probe rows, records written in input order.
    progress.phase("masking");
    let mut writer = settings.out.as_ref().map(|dir| RecordWriter::create(dir)).transpose()?;
    let mut summary = SummaryAccumulator::new(settings.params);
    let mut picks = Picks::default();
    let mut stage_two_time = Duration::ZERO;
    let mut internal_time = Duration::ZERO;
    let mut write_error: Option<anyhow::Error> = None;
    // (file, its audit) for every frame that passed stage 1.
    let valid: Vec<(PathBuf, usize)> = files.iter().zip(&index_of).filter_map(|(p, i)| i.map(|i| (p.clone(), i))).collect();
    ordered_pool(
        &valid,
        &planners,
        |planner, (path, audit)| {
            let frame = read_checked(planner, path, &limits)?;
            let first = &firsts[*audit];
            let started = now();
            let mut record = stage_two(planner, &frame, first, &settings.params, &masking).map_err(|e| e.to_string())?;
            let elapsed = started.elapsed();
            let started = now();
            if settings.internal {
                internal_effect(planner, &frame, first, &mut record, &masking).map_err(|e| e.to_string())?;
            }
            let internal = started.elapsed();
            Ok((record, frame.truth, (elapsed, internal)))
        },
        |k, result: Result<Masked, String>| {
            progress.tick();
            match result {
                Ok((record, truth, (elapsed, internal))) => {
                    stage_two_time += elapsed;
                    internal_time += internal;
                    summary.add(&record, truth.as_ref());
                    if let Some(w) = writer.as_mut()
                        && let Err(e) = w.write(&record)
                    {
                        write_error.get_or_insert(e);
                    }
                    picks.offer(&record);
                }
                Err(e) => rejected.push((valid[k].0.clone(), e)),
            }
        },
    );
    progress.finish();
    if let Some(e) = write_error {
        return Err(e);
    }

    let mut summary = summary.finish();
    let stage_one_time: Duration = stage.iter().flatten().map(|s| s.elapsed).sum();
    if summary.frames > 0 {
        summary.audit_ms_per_frame = Some((stage_one_time + stage_two_time).as_secs_f64() * 1e3 / summary.frames as f64);
        summary.internal_ms_per_frame = settings.internal.then(|| internal_time.as_secs_f64() * 1e3 / summary.frames as f64);
    }
    if let Some(planner) = planners.first() {
        let paths: Vec<PathBuf> = valid.iter().map(|(p, _)| p.clone()).collect();
        summary.plan_ms_single = single_plan_ms(planner, &paths, &limits);
    }
    if let Some(dir) = &settings.out {
        if let Some(w) = writer {
            w.finish()?;
        }
        write_atomic(&dir.join("summary.json"), &(serde_json::to_string_pretty(&summary)? + "\n"))?;
        write_atomic(&dir.join("summary.md"), &crate::audit_report::markdown(&summary, &settings.params, &rejected))?;
        crate::audit_figures::write_audit_figures(dir, &picks.affected(), &picks.disagreeing(), &summary, &settings.params)?;
    }
    Ok(AuditOutcome { summary, rejected })
}

fn read_checked(planner: &OnnxPlanner, path: &Path, limits: &FrameLimits) -> Result<Frame, String> {
    let frame = read_frame(path, limits).map_err(|e| e.problems.iter().map(ToString::to_string).collect::<Vec<_>>().join("; "))?;
    planner.check_frame(&frame)?;
    Ok(frame)
}

fn load_planners(settings: &AuditSettings, workers: usize, first: &mut Option<OnnxPlanner>) -> anyhow::Result<Vec<OnnxPlanner>> {
    let mut out = Vec::with_capacity(workers);
    if let Some(p) = first.take() {
        out.push(p);
    }
    while out.len() < workers {
        out.push(OnnxPlanner::load(&settings.model, &settings.engine)?);
    }
    Ok(out)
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
fn ordered_pool<T, R, W, D>(items: &[T], planners: &[OnnxPlanner], work: W, mut done: D)
where
    T: Sync,
    R: Send,
    W: Fn(&OnnxPlanner, &T) -> Result<R, String> + Sync,
    D: FnMut(usize, Result<R, String>),
{
    let next = AtomicUsize::new(0);
    let (tx, rx) = mpsc::sync_channel::<(usize, Result<R, String>)>(planners.len() * 4);
    std::thread::scope(|scope| {
        for planner in planners {
            let tx = tx.clone();
            let (next, work) = (&next, &work);
            scope.spawn(move || {
                loop {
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
            pending.insert(i, r);
            while let Some(r) = pending.remove(&expected) {
                done(expected, r);
                expected += 1;
            }
        }
    });
}

/// One full-scene, batch-1 call on each of up to 15 frames (each read fresh,
/// as the audit's own calls meet them), median in milliseconds: the cost the
/// per-frame audit is compared with.
fn single_plan_ms(planner: &OnnxPlanner, paths: &[PathBuf], limits: &FrameLimits) -> Option<f64> {
    let mut samples: Vec<f64> = paths
        .iter()
        .take(15)
        .filter_map(|path| {
            let frame = read_frame(path, limits).ok()?;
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
#[derive(Default)]
struct Picks {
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
    fn affected(&self) -> Vec<FrameRecord> {
        self.affected.iter().map(|(_, r)| r.clone()).collect()
    }
    fn disagreeing(&self) -> Vec<FrameRecord> {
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

/// audit.jsonl, written to a temporary file and renamed when complete, so a
/// reader never sees a half-written run.
struct RecordWriter {
    tmp: PathBuf,
    path: PathBuf,
    out: BufWriter<std::fs::File>,
}

impl RecordWriter {
    fn create(dir: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let path = dir.join("audit.jsonl");
        let tmp = dir.join(".audit.jsonl.tmp");
        let file = std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        Ok(Self { tmp, path, out: BufWriter::new(file) })
    }
    fn write(&mut self, record: &FrameRecord) -> anyhow::Result<()> {
        serde_json::to_writer(&mut self.out, record)?;
        self.out.write_all(b"\n").with_context(|| format!("writing {}", self.tmp.display()))
    }
    fn finish(mut self) -> anyhow::Result<()> {
        self.out.flush().with_context(|| format!("writing {}", self.tmp.display()))?;
        std::fs::rename(&self.tmp, &self.path).with_context(|| format!("writing {}", self.path.display()))
    }
}

pub fn write_atomic(path: &Path, text: &str) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}

/// A progress bar on a terminal, silent otherwise.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
}

impl Progress {
    fn new(enabled: bool, total: usize) -> Self {
        let bar = enabled.then(|| {
            let bar = indicatif::ProgressBar::new(total as u64);
            if let Ok(style) = indicatif::ProgressStyle::with_template("{msg:>9} [{bar:40}] {pos}/{len} frames  {per_sec}  eta {eta}") {
                bar.set_style(style.progress_chars("=> "));
            }
            bar
        });
        Self { bar }
    }
    fn phase(&self, name: &'static str) {
        if let Some(b) = &self.bar {
            b.set_position(0);
            b.set_message(name);
        }
    }
    fn tick(&self) {
        if let Some(b) = &self.bar {
            b.inc(1);
        }
    }
    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// Errors as the user should read them.
pub fn describe_rejected(rejected: &[(PathBuf, String)]) -> String {
    rejected.iter().map(|(p, e)| format!("  {}: {e}", p.display())).collect::<Vec<_>>().join("\n")
}
