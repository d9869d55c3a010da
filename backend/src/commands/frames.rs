//! `cadet frames inspect | validate` (and `synth`, which
//! [`crate::frames::synth`] writes).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use cadet_core::PhysicsParams;
use cadet_report::table::printable;

use crate::frames::{Frame, FrameLimits, is_descriptive, list_frames, read_frame};
use crate::runner::FramesError;

/// A readable summary of one frame file.
pub fn inspect(path: &Path) -> anyhow::Result<String> {
    let frame = read_frame(path, &FrameLimits::default())?;
    Ok(describe(&frame))
}

fn describe(f: &Frame) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{}", printable(&f.path.display().to_string()));
    let _ = writeln!(s, "  frame_id     {}", printable(&f.frame_id));
    let _ = writeln!(s, "  environment  {}", printable(&f.environment));
    let _ = writeln!(s, "  agents       {}", f.agents.len());
    let _ = writeln!(s, "  ego velocity ({:.2}, {:.2}) m/s", f.ego.vx_mps, f.ego.vy_mps);
    let _ = writeln!(s, "  timestep     {} s{}", f.timestep_s, f.plan_is_delta.map_or(String::new(), |d| format!(", plan_is_delta={d}")));
    let mut counts: Vec<(String, usize)> = f.class_names.iter().map(|c| (c.clone(), 0)).collect();
    for &c in &f.class_index {
        counts[c].1 += 1;
    }
    let classes: Vec<String> = counts.iter().filter(|(_, n)| *n > 0).map(|(c, n)| format!("{c} {n}")).collect();
    let _ = writeln!(s, "  classes      {}", printable(&classes.join(", ")));
    let lane = PhysicsParams::default().config().lane_half_width_m;
    let in_corridor = f.agents.iter().filter(|a| a.y_m.abs() - 0.5 * a.width_m < lane && a.x_m > 0.0).count();
    let _ = writeln!(s, "  in corridor  {} ahead within |y| <= {lane:.0} m", cadet_report::table::counted(in_corridor, "agent"));
    let (lo, hi) = f.agents.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), a| (lo.min(a.confidence), hi.max(a.confidence)));
    let _ = writeln!(s, "  scores       {lo:.2} .. {hi:.2}");
    // The tensors that exist for the head alone (a head may take the descriptive ones too).
    let _ = writeln!(s, "  model inputs");
    for (name, t) in f.inputs.iter().filter(|(name, _)| !is_descriptive(name)) {
        let _ = writeln!(s, "    {:<22} {} {:?}", printable(name), t.values.dtype_name(), t.shape);
    }
    match &f.truth {
        Some(t) => {
            let boxes = t.future_boxes.as_ref().map_or_else(
                || String::from("no future boxes (no collision rates)"),
                |steps| format!("{} future boxes", steps.iter().map(Vec::len).sum::<usize>()),
            );
            let valid = t.gt_valid.iter().filter(|&&v| v).count();
            let _ = writeln!(s, "  ground truth gt_plan {} steps ({valid} valid) at {} s, {boxes}", t.gt_plan.len(), t.timestep_s);
        }
        None => {
            let _ = writeln!(s, "  ground truth none (no open-loop metrics)");
        }
    }
    s
}

/// The frame files `paths` name: files as given, folders by their
/// `*.safetensors` files; an error when there are none.
pub fn frame_files(paths: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let files = list_frames(paths).context("listing frame files")?;
    if files.is_empty() {
        return Err(FramesError::none_found(paths).into());
    }
    Ok(files)
}

/// Validates every file; returns (report text, number of invalid files).
pub fn validate(paths: &[PathBuf]) -> anyhow::Result<(String, usize)> {
    let files = frame_files(paths)?;
    let mut report = String::new();
    let mut invalid = 0;
    for file in &files {
        match read_frame(file, &FrameLimits::default()) {
            Ok(frame) => {
                let _ = writeln!(report, "ok       {} ({} agents)", file.display(), frame.agents.len());
            }
            Err(e) => {
                invalid += 1;
                let _ = writeln!(report, "INVALID  {}", file.display());
                for p in &e.problems {
                    let _ = writeln!(report, "         - {p}");
                }
            }
        }
    }
    let _ = writeln!(report, "{} of {} files valid", files.len() - invalid, files.len());
    Ok((report, invalid))
}

#[cfg(test)]
mod tests {
    #[test]
    fn control_and_bidi_characters_are_escaped_for_the_terminal() {
        use super::printable;
        assert_eq!(printable("scene\u{0}-1\n\u{202e}ab\u{200e}"), "scene\\u{0}-1\\u{a}\\u{202e}ab\\u{200e}");
        assert_eq!(printable("spurgen-seed2-scene0001 ü"), "spurgen-seed2-scene0001 ü");
    }
}
