//! Writing results to files: atomically (a reader never sees a half-written
//! file), and the report files of an audit, which `cadet audit --out` and the
//! server's run folders share.

use std::path::{Path, PathBuf};

use anyhow::Context;
use cadet_core::AuditParams;
use cadet_core::method::physics::PhysicsParams;
use cadet_core::record::Summary;
use cadet_report::audit_figures::audit_figures;
use cadet_report::audit_tables::summary_document;

use crate::runner::FigureFrames;

/// Writes every file of `files` or none ([`crate::atomic::write_all`]).
pub fn write_all(files: &[(PathBuf, Vec<u8>)]) -> anyhow::Result<()> {
    crate::atomic::write_all(files).map_err(|(path, e)| anyhow::Error::new(e).context(format!("writing {}", path.display())))
}

/// [`write_all`] with files already written to their temporaries, `staged`
/// as `(temporary, path)` ([`crate::atomic::write_all_staged`]).
pub fn write_all_staged(staged: &[(PathBuf, PathBuf)], files: &[(PathBuf, Vec<u8>)]) -> anyhow::Result<()> {
    crate::atomic::write_all_staged(staged, files).map_err(|(path, e)| anyhow::Error::new(e).context(format!("writing {}", path.display())))
}

/// summary.md and the audit's figures for `dir`, as `(path, bytes)`: the
/// report files of a run, written as one set ([`write_all`]).
pub fn audit_report_files(dir: &Path, summary: &Summary, params: &AuditParams, frames: &FigureFrames) -> Vec<(PathBuf, Vec<u8>)> {
    let figures =
        audit_figures(&frames.affected(), &frames.disagreeing(), summary, params, &PhysicsParams::default().with_reach(summary.reach));
    let markdown = (dir.join("summary.md"), summary_document(summary, params).markdown().into_bytes());
    std::iter::once(markdown).chain(figures.into_iter().map(|f| (dir.join(&f.name), f.svg.into_bytes()))).collect()
}

/// summary.md and the audit's figures in `dir` (created when missing), all
/// or none; then the earlier run's per-frame figures this one did not
/// write go.
pub fn write_audit_report(dir: &Path, summary: &Summary, params: &AuditParams, frames: &FigureFrames) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let files = audit_report_files(dir, summary, params, frames);
    write_all(&files)?;
    remove_stale_frame_figures(dir, &files)
}

/// Removes the per-frame figures (`sensitivity_k.svg`, `flags_k.svg`) of an
/// earlier audit into the same folder that this one did not write: they
/// would show another run's frames beside this run's audit.jsonl.
pub fn remove_stale_frame_figures(dir: &Path, written: &[(PathBuf, Vec<u8>)]) -> anyhow::Result<()> {
    let per_frame = |name: &str| {
        ["sensitivity_", "flags_"].iter().any(|prefix| {
            name.strip_prefix(prefix)
                .and_then(|rest| rest.strip_suffix(".svg"))
                .is_some_and(|k| !k.is_empty() && k.bytes().all(|b| b.is_ascii_digit()))
        })
    };
    let entries = std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))?;
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if per_frame(&name) && !written.iter().any(|(path, _)| path.file_name() == Some(entry.file_name().as_os_str())) {
            let path = entry.path();
            std::fs::remove_file(&path).with_context(|| format!("removing the earlier run's {}", path.display()))?;
        }
    }
    Ok(())
}
