//! Writing results to files: atomically (a reader never sees a half-written
//! file), and the report files of an audit, which `cadet audit --out` and the
//! server's run folders share.

use std::path::{Path, PathBuf};

use anyhow::Context;
use cadet_core::AuditParams;
use cadet_core::method::physics::PhysicsParams;
use cadet_core::record::Summary;
use cadet_report::Figure;
use cadet_report::audit_figures::audit_figures;
use cadet_report::audit_tables::summary_document;

use crate::runner::FigureFrames;

/// Writes `text` to `path` whole or not at all ([`crate::atomic`]).
pub fn write_atomic(path: &Path, text: &str) -> anyhow::Result<()> {
    crate::atomic::write(path, text.as_bytes()).with_context(|| format!("writing {}", path.display()))
}

/// Writes every file of `files` or none ([`crate::atomic::write_all`]).
pub fn write_all(files: &[(PathBuf, Vec<u8>)]) -> anyhow::Result<()> {
    crate::atomic::write_all(files).map_err(|(path, e)| anyhow::Error::new(e).context(format!("writing {}", path.display())))
}

/// Writes each figure into `dir` (which must exist); returns the paths.
pub fn write_figures(dir: &Path, figures: &[Figure]) -> anyhow::Result<Vec<PathBuf>> {
    figures
        .iter()
        .map(|f| {
            let path = dir.join(&f.name);
            write_atomic(&path, &f.svg)?;
            Ok(path)
        })
        .collect()
}

/// summary.md and the audit's figures in `dir` (created when missing).
pub fn write_audit_report(dir: &Path, summary: &Summary, params: &AuditParams, frames: &FigureFrames) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    write_atomic(&dir.join("summary.md"), &summary_document(summary, params).markdown())?;
    let figures =
        audit_figures(&frames.affected(), &frames.disagreeing(), summary, params, &PhysicsParams::default().with_reach(summary.reach));
    write_figures(dir, &figures)?;
    remove_stale_frame_figures(dir, &figures)
}

/// Removes the per-frame figures (`sensitivity_k.svg`, `flags_k.svg`) of an
/// earlier audit into the same folder that this one did not write: they
/// would show another run's frames beside this run's audit.jsonl.
fn remove_stale_frame_figures(dir: &Path, written: &[Figure]) -> anyhow::Result<()> {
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
        if per_frame(&name) && !written.iter().any(|f| f.name == name) {
            let path = entry.path();
            std::fs::remove_file(&path).with_context(|| format!("removing the earlier run's {}", path.display()))?;
        }
    }
    Ok(())
}
