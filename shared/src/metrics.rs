//! Plan distances and flag quality.

use serde::Serialize;

/// `||a - b||_2` over all waypoints (Frobenius norm), in metres: the raw
/// reliance r_i of paper Eq. 4.
pub fn plan_change_m(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    let sum: f64 = a
        .iter()
        .zip(b)
        .map(|(p, q)| {
            let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
            dx * dx + dy * dy
        })
        .sum();
    libm::sqrt(sum)
}

/// Norm of a plan's waypoints, in metres.
pub fn plan_norm_m(a: &[[f64; 2]]) -> f64 {
    libm::sqrt(a.iter().map(|p| p[0] * p[0] + p[1] * p[1]).sum())
}

/// The normalised plan distance d(a, a') of the probes, in [0, 1]: the plan
/// change relative to the reference plan's norm (floored at 1 m so a
/// standing ego does not divide by zero), clipped at 1.
pub fn plan_distance(reference: &[[f64; 2]], other: &[[f64; 2]]) -> f64 {
    relative_change(plan_change_m(reference, other), reference)
}

/// A plan change of `change_m` relative to `reference`'s norm, floored at
/// 1 m and clipped at 1: the one home of d's normalisation.
pub fn relative_change(change_m: f64, reference: &[[f64; 2]]) -> f64 {
    (change_m / plan_norm_m(reference).max(1.0)).min(1.0)
}

/// Flag precision, recall and F1 against construction ground truth; NaN
/// where undefined (written `null`): precision when nothing is flagged,
/// recall when there is nothing to find, F1 when both.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct FlagScore {
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
}

/// Equal when every number is the same, an undefined one (NaN) included:
/// two audits that both flag nothing score alike (and a page that keeps a
/// score does not see a change where there is none).
impl PartialEq for FlagScore {
    fn eq(&self, other: &Self) -> bool {
        let same = |a: f64, b: f64| a.total_cmp(&b).is_eq();
        same(self.precision, other.precision) && same(self.recall, other.recall) && same(self.f1, other.f1)
    }
}

/// Confusion counts for flags against labels.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FlagCounts {
    pub true_positive: usize,
    pub false_positive: usize,
    pub false_negative: usize,
}

impl FlagCounts {
    pub fn add(&mut self, flagged: bool, spurious: bool) {
        match (flagged, spurious) {
            (true, true) => self.true_positive += 1,
            (true, false) => self.false_positive += 1,
            (false, true) => self.false_negative += 1,
            (false, false) => {}
        }
    }

    /// Precision, recall and F1 = 2TP / (2TP + FP + FN) (the harmonic mean
    /// of the two where both are defined, and 0 when nothing found is
    /// spurious); an empty denominator is undefined (NaN), never a made-up 0.
    pub fn score(&self) -> FlagScore {
        let ratio = |num: usize, den: usize| if den == 0 { f64::NAN } else { num as f64 / den as f64 };
        let (tp, fp, fn_) = (self.true_positive, self.false_positive, self.false_negative);
        FlagScore { precision: ratio(tp, tp + fp), recall: ratio(tp, tp + fn_), f1: ratio(2 * tp, 2 * tp + fp + fn_) }
    }
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn plan_change_is_frobenius_norm() {
        let a = [[1.0, 0.0], [2.0, 0.0]];
        let b = [[1.0, 3.0], [2.0, 4.0]];
        assert!((plan_change_m(&a, &b) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn plan_distance_is_relative_and_clipped() {
        let a = [[3.0, 0.0], [4.0, 0.0]]; // norm 5
        let b = [[3.0, 1.0], [4.0, 0.0]];
        assert!((plan_distance(&a, &b) - 0.2).abs() < 1e-12);
        let far = [[300.0, 0.0], [400.0, 0.0]];
        assert_eq!(plan_distance(&a, &far), 1.0);
        // A standing plan is measured against the 1 m floor.
        let still = [[0.0, 0.0], [0.0, 0.0]];
        let moved = [[0.0, 0.5], [0.0, 0.0]];
        assert!((plan_distance(&still, &moved) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn f1_from_hand_counts() {
        let counts = FlagCounts { true_positive: 8, false_positive: 2, false_negative: 8 };
        let s = counts.score();
        assert!((s.precision - 0.8).abs() < 1e-12);
        assert!((s.recall - 0.5).abs() < 1e-12);
        assert!((s.f1 - 2.0 * 0.4 / 1.3).abs() < 1e-12);
        // Nothing flagged: precision is undefined, recall and F1 are 0.
        let none_flagged = FlagCounts { true_positive: 0, false_positive: 0, false_negative: 5 }.score();
        assert!(none_flagged.precision.is_nan() && none_flagged.recall == 0.0 && none_flagged.f1 == 0.0, "{none_flagged:?}");
        // Nothing to find and a false flag: recall undefined, precision and F1 0.
        let nothing_to_find = FlagCounts { true_positive: 0, false_positive: 3, false_negative: 0 }.score();
        assert!(nothing_to_find.recall.is_nan() && nothing_to_find.precision == 0.0 && nothing_to_find.f1 == 0.0);
        let empty = FlagCounts::default().score();
        assert!(empty.precision.is_nan() && empty.recall.is_nan() && empty.f1.is_nan(), "{empty:?}");
        assert_eq!(empty, FlagCounts::default().score(), "undefined equals undefined");
        assert_ne!(empty, none_flagged);
    }

    #[test]
    fn counts_add_up_flag_by_flag() {
        let mut counts = FlagCounts::default();
        for (flagged, spurious) in [(true, true), (true, true), (true, false), (false, true), (false, true), (false, true), (false, false)]
        {
            counts.add(flagged, spurious);
        }
        assert_eq!(counts, FlagCounts { true_positive: 2, false_positive: 1, false_negative: 3 });
        // Precision 2/3, recall 2/5, F1 2pr/(p+r) = 0.5.
        let s = counts.score();
        assert!((s.precision - 2.0 / 3.0).abs() < 1e-12 && (s.recall - 0.4).abs() < 1e-12 && (s.f1 - 0.5).abs() < 1e-12, "{s:?}");
    }
}
