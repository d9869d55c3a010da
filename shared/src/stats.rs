//! One-way ANOVA (the invariance-only baseline's test) and mean / standard
//! deviation over seeds. The F distribution comes from `statrs`.

use serde::Serialize;
use statrs::distribution::{ContinuousCDF, FisherSnedecor};

/// Result of a one-way ANOVA.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Anova {
    pub f: f64,
    pub df_between: f64,
    pub df_within: f64,
    pub p_value: f64,
}

/// One-way ANOVA over the non-empty groups. `None` when the test is
/// undefined: fewer than two non-empty groups, no within-group degrees of
/// freedom, or no variance at all (every value equal: nothing to reject).
/// Zero within-group variance with differing means is a certain rejection
/// (F = inf, p = 0).
pub fn one_way_anova(groups: &[&[f64]]) -> Option<Anova> {
    let groups: Vec<&[f64]> = groups.iter().copied().filter(|g| !g.is_empty()).collect();
    let k = groups.len();
    let n: usize = groups.iter().map(|g| g.len()).sum();
    if k < 2 || n <= k {
        return None;
    }
    let grand = groups.iter().flat_map(|g| g.iter()).sum::<f64>() / n as f64;
    let mut ss_between = 0.0;
    let mut ss_within = 0.0;
    for g in &groups {
        let m = mean(g);
        ss_between += g.len() as f64 * (m - grand) * (m - grand);
        ss_within += g.iter().map(|v| (v - m) * (v - m)).sum::<f64>();
    }
    let df_between = (k - 1) as f64;
    let df_within = (n - k) as f64;
    // Relative tolerance: sums of squares below it are rounding noise.
    let scale = groups.iter().flat_map(|g| g.iter()).map(|v| v * v).sum::<f64>().max(f64::MIN_POSITIVE);
    let negligible = 1e-24 * scale;
    if ss_within <= negligible {
        if ss_between <= negligible {
            return None;
        }
        return Some(Anova { f: f64::INFINITY, df_between, df_within, p_value: 0.0 });
    }
    let f = (ss_between / df_between) / (ss_within / df_within);
    let dist = FisherSnedecor::new(df_between, df_within).ok()?;
    let p_value = (1.0 - dist.cdf(f)).clamp(0.0, 1.0);
    Some(Anova { f, df_between, df_within, p_value })
}

pub fn mean(values: &[f64]) -> f64 {
    if values.is_empty() { 0.0 } else { values.iter().sum::<f64>() / values.len() as f64 }
}

/// Sample standard deviation (n - 1); 0 for fewer than two values.
pub fn sample_sd(values: &[f64]) -> f64 {
    if values.len() < 2 {
        return 0.0;
    }
    let m = mean(values);
    let var = values.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (values.len() - 1) as f64;
    libm::sqrt(var)
}

/// A sum of floats whose value does not depend on the order of its terms:
/// a set of frames gives the same bits in any input order (sigma, the mean
/// query, the audit summary's means). The running sum is kept exactly, as a
/// few non-overlapping floats (Shewchuk's partials), and rounded once, to
/// the nearest float, when read: Python's `math.fsum`.
#[derive(Debug, Clone, Default)]
pub struct ExactSum {
    partials: Vec<f64>,
    /// The sum of the non-finite terms (and of any finite ones whose sum
    /// overflowed), which decide the value when there are any.
    special: Option<f64>,
}

impl ExactSum {
    pub fn add(&mut self, term: f64) {
        if !term.is_finite() {
            *self.special.get_or_insert(0.0) += term;
            return;
        }
        let mut x = term;
        let mut kept = 0;
        for k in 0..self.partials.len() {
            let mut y = self.partials[k];
            if x.abs() < y.abs() {
                core::mem::swap(&mut x, &mut y);
            }
            let hi = x + y;
            if !hi.is_finite() {
                // Finite terms past f64::MAX: the sum is that infinity.
                *self.special.get_or_insert(0.0) += hi;
                return;
            }
            let lo = y - (hi - x);
            if lo != 0.0 {
                self.partials[kept] = lo;
                kept += 1;
            }
            x = hi;
        }
        self.partials.truncate(kept);
        self.partials.push(x);
    }

    /// The exact sum rounded to the nearest float (ties to even).
    pub fn value(&self) -> f64 {
        if let Some(special) = self.special {
            return special;
        }
        let p = &self.partials;
        let Some(mut n) = p.len().checked_sub(1) else { return 0.0 };
        let mut hi = p[n];
        let mut lo = 0.0;
        while n > 0 {
            let x = hi;
            n -= 1;
            let y = p[n];
            hi = x + y;
            lo = y - (hi - x);
            if lo != 0.0 {
                break;
            }
        }
        // A tie at hi's last bit is decided by the sign of the partials below.
        if n > 0 && ((lo < 0.0 && p[n - 1] < 0.0) || (lo > 0.0 && p[n - 1] > 0.0)) {
            let twice = lo * 2.0;
            let x = hi + twice;
            if twice == x - hi {
                hi = x;
            }
        }
        hi
    }
}

impl PartialEq for ExactSum {
    fn eq(&self, other: &Self) -> bool {
        self.value() == other.value()
    }
}

impl Extend<f64> for ExactSum {
    fn extend<I: IntoIterator<Item = f64>>(&mut self, terms: I) {
        for t in terms {
            self.add(t);
        }
    }
}

/// Mean and sample standard deviation of a metric over seeds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct MeanSd {
    pub mean: f64,
    pub sd: f64,
}

impl MeanSd {
    pub fn of(values: &[f64]) -> Self {
        Self { mean: mean(values), sd: sample_sd(values) }
    }
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    fn exact(terms: &[f64]) -> f64 {
        let mut sum = ExactSum::default();
        sum.extend(terms.iter().copied());
        sum.value()
    }

    #[test]
    fn an_exact_sum_is_rounded_once_and_free_of_order() {
        // Reference: Python's math.fsum on the same terms.
        assert_eq!(exact(&[0.1; 10]), 1.0, "a naive sum gives 0.9999999999999999");
        assert_eq!(exact(&[1e100, 1.0, -1e100]), 1.0, "a naive sum gives 0");
        assert_eq!(exact(&[1e16, 1.0, 1e-16]), 10_000_000_000_000_002.0, "the tie broken by the term below it");
        assert_eq!(exact(&[]), 0.0);
        let terms = [0.3, 1e-17, -0.2, 7.25e3, 1e-9, -7.25e3, 0.1];
        let mut reversed = terms;
        reversed.reverse();
        assert_eq!(exact(&terms).to_bits(), exact(&reversed).to_bits());
        assert_eq!(exact(&terms), 0.200_000_000_999_999_98);
        assert!(exact(&[1.0, f64::INFINITY]).is_infinite() && exact(&[f64::INFINITY, f64::NEG_INFINITY]).is_nan());
        assert_eq!(exact(&[f64::MAX, f64::MAX]), f64::INFINITY, "an overflow is the infinity it is");
    }

    #[test]
    fn anova_matches_reference_values() {
        // Reference: scipy.stats.f_oneway([6,8,4,5,3,4],[8,12,9,11,6,8],[13,9,11,8,7,12])
        // F = 9.264705882352942, p = 0.0023987773293929083.
        let a = [6.0, 8.0, 4.0, 5.0, 3.0, 4.0];
        let b = [8.0, 12.0, 9.0, 11.0, 6.0, 8.0];
        let c = [13.0, 9.0, 11.0, 8.0, 7.0, 12.0];
        let r = one_way_anova(&[&a, &b, &c]).unwrap();
        assert!((r.f - 9.264_705_882_352_942).abs() < 1e-9, "F = {}", r.f);
        assert!((r.p_value - 0.002_398_777_329_392_908_3).abs() < 1e-9, "p = {}", r.p_value);
        assert_eq!((r.df_between, r.df_within), (2.0, 15.0));
    }

    #[test]
    fn anova_of_identical_groups_is_not_significant() {
        // scipy: f_oneway([1,2,3],[1,2,3]) -> F = 0, p = 1.
        let r = one_way_anova(&[&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]]).unwrap();
        assert!(r.f.abs() < 1e-12);
        assert!((r.p_value - 1.0).abs() < 1e-12);
    }

    #[test]
    fn anova_second_reference() {
        // scipy: f_oneway([1,2,3,4],[2,3,4,5],[5,6,7,8]) -> F = 10.4, p = 0.004572125092826616.
        let r = one_way_anova(&[&[1.0, 2.0, 3.0, 4.0], &[2.0, 3.0, 4.0, 5.0], &[5.0, 6.0, 7.0, 8.0]]).unwrap();
        assert!((r.f - 10.4).abs() < 1e-9);
        assert!((r.p_value - 0.004_572_125_092_826_616).abs() < 1e-9, "p = {}", r.p_value);
    }

    #[test]
    fn anova_degenerate_cases() {
        assert_eq!(one_way_anova(&[&[1.0, 2.0]]), None);
        assert_eq!(one_way_anova(&[&[0.0, 0.0], &[0.0, 0.0]]), None);
        let certain = one_way_anova(&[&[0.0, 0.0], &[1.0, 1.0]]).unwrap();
        assert_eq!(certain.p_value, 0.0);
        assert_eq!(one_way_anova(&[&[1.0], &[2.0]]), None);
    }

    #[test]
    fn degenerate_cases_hold_for_values_that_do_not_round_exactly() {
        // 0.1 is not exact in binary: the sums of squares must still come out
        // as the rules say (a difference of products that are equal in exact
        // arithmetic would leave rounding noise above the tolerance).
        assert_eq!(one_way_anova(&[&[0.1; 3], &[0.1; 3]]), None, "every value equal: nothing to reject");
        let certain = one_way_anova(&[&[0.1; 3], &[0.7; 3]]).unwrap();
        assert_eq!((certain.f, certain.p_value), (f64::INFINITY, 0.0), "no spread within, different means");
        // The tolerance is relative: at 1e6 a within-group spread of 1e-6 is rounding noise.
        assert_eq!(one_way_anova(&[&[1e6, 1e6], &[2e6, 2e6 + 1e-6]]).unwrap().f, f64::INFINITY);
        assert!(MeanSd::of(&[0.1, 0.1, 0.1]).sd < 1e-12, "equal values have no spread (and no NaN)");
    }

    #[test]
    fn mean_and_sd() {
        let s = MeanSd::of(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]);
        assert!((s.mean - 5.0).abs() < 1e-12);
        assert!((s.sd - libm::sqrt(32.0 / 7.0)).abs() < 1e-12);
    }
}
