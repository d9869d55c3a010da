//! Plan correction: how far TCM moves a plan, and which scene shows the
//! largest correction.
//!
//! A correction has two measures, each with its own use:
//! - **progress gained** (final x of the TCM plan minus the base plan's,
//!   metres, signed): the paper's correction of "purely spurious caution" on
//!   SpurGen (Sec. VI-C, "advances only 23.0 m ... it advances 35.9 m");
//! - **final displacement** (distance between the two final waypoints,
//!   metres): how far TCM moves a real head's plan, which may also turn; the
//!   audit's figures show the frames it moves most.

/// Progress of a plan along the lane: the x of its last waypoint, metres
/// (0 for an empty plan).
pub fn progress_m(plan: &[[f64; 2]]) -> f64 {
    plan.last().map_or(0.0, |p| p[0])
}

/// What TCM did to one plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanCorrection {
    pub base_progress_m: f64,
    pub tcm_progress_m: f64,
    /// Distance between the final waypoints of the base and the TCM plan.
    pub final_displacement_m: f64,
}

impl PlanCorrection {
    pub fn between(base: &[[f64; 2]], tcm: &[[f64; 2]]) -> Self {
        let final_displacement_m = match (base.last(), tcm.last()) {
            (Some(a), Some(b)) => libm::hypot(a[0] - b[0], a[1] - b[1]),
            _ => 0.0,
        };
        Self { base_progress_m: progress_m(base), tcm_progress_m: progress_m(tcm), final_displacement_m }
    }

    /// Progress TCM gained, metres (negative when it lost some).
    pub fn progress_gain_m(&self) -> f64 {
        self.tcm_progress_m - self.base_progress_m
    }
}

/// One scene's TCM correction, as the largest-correction choice weighs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorrectionCandidate {
    pub index: usize,
    pub progress_gain_m: f64,
    /// Something was masked, every masked agent is spurious by construction
    /// (a false flag would "correct" a causal brake), and the TCM plan comes
    /// near no in-corridor agent: a correction of spurious caution only.
    pub clean: bool,
}

/// The scene whose clean correction gained most progress (the first of
/// equal gains), as the paper's Fig. "TCM efficacy" chooses it.
pub fn largest_correction(candidates: impl IntoIterator<Item = CorrectionCandidate>) -> Option<CorrectionCandidate> {
    let mut best: Option<CorrectionCandidate> = None;
    for c in candidates.into_iter().filter(|c| c.clean) {
        if best.is_none_or(|b| c.progress_gain_m > b.progress_gain_m) {
            best = Some(c);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn correction_measures() {
        let base = [[5.0, 0.0], [10.0, 0.0]];
        let tcm = [[6.0, 0.0], [13.0, 4.0]];
        let c = PlanCorrection::between(&base, &tcm);
        assert_eq!((c.base_progress_m, c.tcm_progress_m, c.progress_gain_m()), (10.0, 13.0, 3.0));
        assert_eq!(c.final_displacement_m, 5.0);
        assert_eq!(PlanCorrection::between(&[], &tcm).final_displacement_m, 0.0);
        assert_eq!(progress_m(&[]), 0.0);
    }

    #[test]
    fn the_largest_clean_gain_wins_and_ties_go_to_the_first() {
        let c = |index, progress_gain_m, clean| CorrectionCandidate { index, progress_gain_m, clean };
        let picked = largest_correction([c(0, 5.0, true), c(1, 9.0, false), c(2, 7.0, true), c(3, 7.0, true)]);
        assert_eq!(picked.map(|p| p.index), Some(2));
        assert_eq!(largest_correction([c(0, 5.0, false)]), None);
        assert_eq!(largest_correction([]), None);
    }
}
