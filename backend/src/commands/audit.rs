//! `cadet audit`: audits an ONNX planning head over a directory of frame
//! files (through [`crate::runner`]) and writes audit.jsonl, summary.json,
//! summary.md and figures.

use std::io::{BufWriter, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use anyhow::{Context, bail};
use cadet_api::Phase;
use cadet_core::AuditParams;
use cadet_core::record::{FrameRecord, NotAudited, Summary};

use crate::frames::source::FrameSource;
use crate::frames::{FrameLimits, list_frames};
use crate::output::{audit_report_files, remove_stale_frame_figures, write_all_staged};
use crate::runner::{AuditJob, FigureFrames, FramesError, Observer, audit_frames, load_planners};
use crate::settings::AuditSettings;

/// How a run ended.
#[derive(Debug)]
pub struct AuditOutcome {
    /// With the frames that could not be audited (`frames_not_audited`).
    pub summary: Summary,
    /// The records, in input order, when the caller asked to keep them.
    pub records: Vec<FrameRecord>,
    /// The few frames the figures draw.
    pub figure_frames: FigureFrames,
}

/// `cadet audit`: the records stream to `--out`'s audit.jsonl as they come.
pub fn run(settings: &AuditSettings) -> anyhow::Result<AuditOutcome> {
    run_keeping(settings, false)
}

/// The audit of `settings`, keeping every record in memory when `keep` (the
/// Python package's `cadet.audit`), and writing `settings.out` when set.
pub fn run_keeping(settings: &AuditSettings, keep: bool) -> anyhow::Result<AuditOutcome> {
    let files = list_frames(&settings.frames).map_err(FramesError::Listing)?;
    if files.is_empty() {
        return Err(FramesError::none_found(&settings.frames).into());
    }
    let job = AuditJob { run: settings.run, limits: FrameLimits::default() };
    // Load the sessions up front so a model that does not fit fails before any work.
    let planners = load_planners(&settings.model, &settings.engine, settings.workers.clamp(1, files.len()))?;
    let sources: Vec<FrameSource> = files.iter().cloned().map(FrameSource::at).collect();
    let mut observer = CliObserver {
        progress: Progress::new(!settings.quiet && std::io::stderr().is_terminal(), files.len()),
        writer: settings.out.as_ref().map(|dir| RecordWriter::create(dir)).transpose()?,
        kept: keep.then(Vec::new),
    };
    let audited = audit_frames(&sources, &planners, &job, None, &AtomicBool::new(false), &mut observer)?;
    observer.progress.finish();
    if let (Some(dir), Some(writer)) = (&settings.out, observer.writer) {
        writer.finish(dir, &audited.summary, &settings.run.params(), &audited.figure_frames)?;
    }
    let records = observer.kept.unwrap_or_default();
    Ok(AuditOutcome { summary: audited.summary, records, figure_frames: audited.figure_frames })
}

/// `cadet audit --out DIR`'s files from an outcome whose records were kept:
/// audit.jsonl, summary.json, summary.md and the figures, the same bytes the
/// command writes.
pub fn write_out(dir: &Path, outcome: &AuditOutcome, params: &AuditParams) -> anyhow::Result<()> {
    let mut writer = RecordWriter::create(dir)?;
    for record in &outcome.records {
        writer.write(record)?;
    }
    writer.finish(dir, &outcome.summary, params, &outcome.figure_frames)
}

/// Records to audit.jsonl, phases and ticks to the progress bar.
struct CliObserver {
    progress: Progress,
    writer: Option<RecordWriter>,
    kept: Option<Vec<FrameRecord>>,
}

impl Observer for CliObserver {
    fn progress(&mut self, phase: Phase, done: usize, _total: usize) {
        if done == 0 {
            self.progress.phase(phase.name());
        } else {
            self.progress.tick();
        }
    }
    fn record(&mut self, _index: usize, record: &FrameRecord) -> anyhow::Result<()> {
        if let Some(kept) = &mut self.kept {
            kept.push(record.clone());
        }
        self.writer.as_mut().map_or(Ok(()), |w| w.write(record))
    }
    fn rejected(&mut self, _index: usize, _reason: &str) {}
}

/// audit.jsonl, written to a temporary file and put in place with the
/// run's other files, all or none ([`RecordWriter::finish`]), so a reader
/// never sees a half-written run or two runs mixed. An audit that fails
/// leaves the folder as it was: the temporary file goes, and so does the
/// folder when this run created it. The folder is locked from the first
/// record to the last file: two audits into one `--out` would share the
/// temporary file and mix their outputs.
struct RecordWriter {
    tmp: PathBuf,
    path: PathBuf,
    out: BufWriter<std::fs::File>,
    created_dir: Option<PathBuf>,
    /// Held, never read: the folder stays locked while the writer lives.
    _lock: Option<std::fs::File>,
    finished: bool,
}

impl RecordWriter {
    fn create(dir: &Path) -> anyhow::Result<Self> {
        if dir.exists() && !dir.is_dir() {
            bail!("{} exists and is not a directory: the audit's outputs go into a folder", dir.display());
        }
        let created_dir = (!dir.exists()).then(|| dir.to_path_buf());
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let lock = lock_dir(dir)?;
        let path = dir.join("audit.jsonl");
        let tmp = dir.join(".audit.jsonl.tmp");
        let file = std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        Ok(Self { tmp, path, out: BufWriter::new(file), created_dir, _lock: lock, finished: false })
    }
    fn write(&mut self, record: &FrameRecord) -> anyhow::Result<()> {
        serde_json::to_writer(&mut self.out, record)?;
        self.out.write_all(b"\n").with_context(|| format!("writing {}", self.tmp.display()))
    }
    /// Puts audit.jsonl in place with summary.json, summary.md and the
    /// figures of `summary`, as one set: a file that cannot be written (a
    /// folder in the way of a figure, a full disk) leaves every earlier
    /// file there as it was. Then the earlier run's per-frame figures that
    /// this run did not draw go.
    fn finish(mut self, dir: &Path, summary: &Summary, params: &AuditParams, figure_frames: &FigureFrames) -> anyhow::Result<()> {
        self.out.flush().with_context(|| format!("writing {}", self.tmp.display()))?;
        let summary_json = (dir.join("summary.json"), (serde_json::to_string_pretty(summary)? + "\n").into_bytes());
        let files: Vec<(PathBuf, Vec<u8>)> =
            std::iter::once(summary_json).chain(audit_report_files(dir, summary, params, figure_frames)).collect();
        write_all_staged(&[(self.tmp.clone(), self.path.clone())], &files)?;
        self.finished = true;
        // Still under the folder's lock (released when `self` drops).
        remove_stale_frame_figures(dir, &files)
    }
}

/// An exclusive advisory lock on the output folder itself (no lock file is
/// left behind), released when the handle closes, also when the process
/// dies. Where a folder cannot be opened as a file (not on Linux), audits
/// go unlocked.
fn lock_dir(dir: &Path) -> anyhow::Result<Option<std::fs::File>> {
    let Ok(handle) = std::fs::File::open(dir) else { return Ok(None) };
    match handle.try_lock() {
        Ok(()) => Ok(Some(handle)),
        Err(std::fs::TryLockError::WouldBlock) => {
            bail!("another cadet audit is writing to {}; wait for it to end, or choose another --out", dir.display())
        }
        Err(std::fs::TryLockError::Error(_)) => Ok(None),
    }
}

impl Drop for RecordWriter {
    fn drop(&mut self) {
        if !self.finished {
            let _ = std::fs::remove_file(&self.tmp);
            if let Some(dir) = &self.created_dir {
                // Only when empty: nothing else of anyone's is removed.
                let _ = std::fs::remove_dir(dir);
            }
        }
    }
}

/// A progress bar on a terminal, silent otherwise.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
}

impl Progress {
    fn new(enabled: bool, total: usize) -> Self {
        let bar = enabled.then(|| {
            let bar = indicatif::ProgressBar::new(total as u64);
            // The label as wide as the longest phase name, `dictionary`; the
            // rate in whole frames (indicatif's `per_sec` prints 4 decimals).
            if let Ok(style) = indicatif::ProgressStyle::with_template("{msg:>10} [{bar:40}] {pos}/{len} frames  {rate}  eta {eta}") {
                let rate = |state: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                    let _ = write!(w, "{:.0}/s", state.per_sec());
                };
                bar.set_style(style.with_key("rate", rate).progress_chars("=> "));
            }
            bar.set_message("starting");
            bar
        });
        Self { bar }
    }
    fn phase(&self, name: &'static str) {
        if let Some(b) = &self.bar {
            // The name first: a redraw between the two shows the old phase at 0.
            b.set_message(name);
            b.set_position(0);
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
pub fn describe_rejected(rejected: &[NotAudited]) -> String {
    rejected.iter().map(|r| format!("  {}: {}", r.file, r.reason)).collect::<Vec<_>>().join("\n")
}
