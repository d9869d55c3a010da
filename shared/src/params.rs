//! The method's parameters, validated at construction (a value that exists
//! is a valid value), and the one error type every rule breaks with.

use serde::Serialize;
use thiserror::Error;

/// A parameter that failed validation, naming the rule it broke.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum ParamError {
    #[error("{name} must be a finite number in [0, 1], got {value}")]
    NotUnit { name: &'static str, value: f64 },
    #[error("{name} must be a finite number > 0, got {value}")]
    NotPositive { name: &'static str, value: f64 },
    #[error("{name} must be a finite number >= 0, got {value}")]
    Negative { name: &'static str, value: f64 },
    #[error("{name} must be a number from 0 to {max}, got {}", plain_or_exponent(*value))]
    NotInRange { name: &'static str, value: f64, max: f64 },
    #[error("rho_lo ({rho_lo}) must not exceed rho_hi ({rho_hi})")]
    GateOrder { rho_lo: f64, rho_hi: f64 },
    #[error("{name} must be at least {min}, got {value}")]
    TooSmall { name: &'static str, value: usize, min: usize },
    #[error("{name} must be at most {max}, got {value}: more is beyond what one run should hold in memory; split it")]
    TooLarge { name: &'static str, value: usize, max: usize },
    #[error("seed_base ({seed_base}) with {seeds} seeds runs past the largest seed, 2^64 - 1 = {}: use a seed_base of at most {}", u64::MAX, ParamError::max_seed_base(*seeds))]
    SeedRange { seed_base: u64, seeds: usize },
}

/// A number as a person types it: `1e300`, not its 301 digits (Rust's
/// `Display` never writes an exponent). Not in the page's wasm: there the
/// exponent's formatting costs 1.7 KB of the budget, and the one range
/// that uses it, SpurGen's noise, is held to 2 m before the core sees it
/// (ARCHITECTURE.md, wasm rules).
fn plain_or_exponent(value: f64) -> String {
    #[cfg(not(target_arch = "wasm32"))]
    if value.is_finite() && value != 0.0 && !(1e-6..1e15).contains(&value.abs()) {
        return format!("{value:e}");
    }
    value.to_string()
}

impl ParamError {
    /// The largest seed base whose `seeds` seeds (seed_base, seed_base + 1,
    /// ...) all fit in a u64: the bound [`ParamError::SeedRange`] names.
    pub fn max_seed_base(seeds: usize) -> u64 {
        u64::MAX - (seeds.max(1) as u64 - 1)
    }

    /// The parameters the broken rule is about (a form marks those fields).
    pub fn names(&self) -> Vec<&'static str> {
        match self {
            Self::NotUnit { name, .. }
            | Self::NotPositive { name, .. }
            | Self::Negative { name, .. }
            | Self::NotInRange { name, .. }
            | Self::TooSmall { name, .. }
            | Self::TooLarge { name, .. } => {
                vec![name]
            }
            Self::GateOrder { .. } => vec!["rho_lo", "rho_hi"],
            Self::SeedRange { .. } => vec!["seed_base", "seeds"],
        }
    }

    /// The same error with the parameter `from` called `to`, for an
    /// interface that spells it otherwise (Python's `lambda_`).
    #[must_use]
    pub fn named_as(mut self, from: &str, to: &'static str) -> Self {
        if let Self::NotUnit { name, .. }
        | Self::NotPositive { name, .. }
        | Self::Negative { name, .. }
        | Self::NotInRange { name, .. }
        | Self::TooSmall { name, .. }
        | Self::TooLarge { name, .. } = &mut self
            && *name == from
        {
            *name = to;
        }
        self
    }
}

/// A choice's value that is none of its names (`removal`, `stability`,
/// `reach`), with the names it takes: every interface refuses it in these
/// words, and the list comes from the choice itself, never typed again.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{choice} `{given}` is not one of {known}")]
pub struct UnknownName {
    choice: &'static str,
    given: String,
    known: String,
}

impl UnknownName {
    /// `given` is cut to 40 characters: it may be a client's whole field.
    pub fn new<'a>(choice: &'static str, given: &str, known: impl IntoIterator<Item = &'a str>) -> Self {
        Self { choice, given: given.chars().take(40).collect(), known: known.into_iter().collect::<Vec<_>>().join(", ") }
    }

    /// The choice the value was given for (a form marks that field).
    pub fn choice(&self) -> &'static str {
        self.choice
    }
}

/// The paper's minimum raw influence: none (every audited agent is scored).
pub const PAPER_MIN_INFLUENCE_M: f64 = 0.0;

/// The default minimum raw influence: 1 m of plan change
/// (`||f - f_without_i||` over the plan's waypoints, Eq. 4). Per-frame
/// normalisation (Eq. 5) makes the most influential agent 1.0 in every
/// frame however small its raw effect, so without a floor a quiet frame's
/// side traffic is "relied on" (issue 14).
///
/// Why 1 m: over a 6-waypoint plan it is 0.41 m RMS per waypoint, the size
/// of a planner's own open-loop error against the expert (nuScenes
/// planners: L2 0.3 m at 1 s, 0.6 m on average; the highway heads: RMS
/// 0.13-0.34 m per waypoint on average over their test frames, 0.32-0.87 m
/// at the 90th percentile),
/// so a smaller change cannot be told from imitation error. The evidence
/// (`cargo run --release -p cadet-core --example influence_floor`, and
/// `python tools/highway/check_floor.py` on the highway heads): no agent PCR
/// flags on SpurGen moves the plan by less than 1.68 m, so SpurGen's PCR
/// numbers do not change; on the highway heads in `fixtures/highway`
/// (`cadet.audit` of their test frames with the floor at 0) the side traffic
/// the expert never reacts to moves the plan by 0.03-0.07 m (median per
/// head, 90th percentile 0.09-0.23 m) while a sign in a sign-only frame
/// moves the plan of a head trained on confounded logs by 2.6-5.4 m (median
/// per head; 24-25 of each head's 25 such signs by 1 m or more). These are
/// the heads shipped now, trained with side traffic masked at random; the
/// heads before them gave 0.09-0.17 m (p90 0.32-0.50 m) and 3.7-4.2 m.
pub const DEFAULT_MIN_INFLUENCE_M: f64 = 1.0;

/// Validated PCR parameters (paper Eqs. 7-8 and the flag set F of Eq. 13):
/// theta, rho_lo, rho_hi in [0, 1] with rho_lo <= rho_hi, lambda finite and
/// not negative, and the minimum raw influence (metres, finite, not
/// negative) below which an agent is not scored.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AuditParams {
    theta: f64,
    rho_lo: f64,
    rho_hi: f64,
    lambda: f64,
    min_influence_m: f64,
}

impl Default for AuditParams {
    /// The paper's defaults: theta 0.5, rho_lo 0.2, rho_hi 0.6, lambda 1.0;
    /// the minimum raw influence [`DEFAULT_MIN_INFLUENCE_M`].
    fn default() -> Self {
        Self { theta: 0.5, rho_lo: 0.2, rho_hi: 0.6, lambda: 1.0, min_influence_m: DEFAULT_MIN_INFLUENCE_M }
    }
}

impl AuditParams {
    /// The four parameters of Eqs. 7-8, with the default minimum raw
    /// influence ([`AuditParams::with_min_influence_m`] sets another).
    pub fn new(theta: f64, rho_lo: f64, rho_hi: f64, lambda: f64) -> Result<Self, ParamError> {
        for (name, value) in [("theta", theta), ("rho_lo", rho_lo), ("rho_hi", rho_hi)] {
            if !(value.is_finite() && (0.0..=1.0).contains(&value)) {
                return Err(ParamError::NotUnit { name, value });
            }
        }
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(ParamError::Negative { name: "lambda", value: lambda });
        }
        if rho_lo > rho_hi {
            return Err(ParamError::GateOrder { rho_lo, rho_hi });
        }
        Ok(Self { theta, rho_lo, rho_hi, lambda, min_influence_m: DEFAULT_MIN_INFLUENCE_M })
    }

    pub fn theta(&self) -> f64 {
        self.theta
    }
    pub fn rho_lo(&self) -> f64 {
        self.rho_lo
    }
    pub fn rho_hi(&self) -> f64 {
        self.rho_hi
    }
    pub fn lambda(&self) -> f64 {
        self.lambda
    }
    pub fn min_influence_m(&self) -> f64 {
        self.min_influence_m
    }

    /// Whether an agent whose ablation changed the plan by `influence_raw_m`
    /// is scored at all (at the floor: yes). Below it the agent gets no PCR
    /// and no flag from any influence-based rule: the normalised influence
    /// of a negligible plan change says nothing about reliance.
    pub fn scores(&self, influence_raw_m: f64) -> bool {
        influence_raw_m >= self.min_influence_m
    }

    /// The hard gate of Eq. 8: an agent this plausible is protected, never flagged.
    pub fn protects(&self, rho: f64) -> bool {
        rho >= self.rho_hi
    }

    /// Physically implausible by the prior: the physics-only baseline flags
    /// these agents and the CSI-rho probe deletes them.
    pub fn implausible(&self, rho: f64) -> bool {
        rho < self.rho_lo
    }

    /// The same parameters with one value replaced (re-validated).
    pub fn with_theta(self, theta: f64) -> Result<Self, ParamError> {
        self.replaced(theta, self.rho_lo, self.rho_hi, self.lambda)
    }
    /// With a new rho_hi; rho_lo is lowered to rho_hi if it would exceed it.
    pub fn with_rho_hi(self, rho_hi: f64) -> Result<Self, ParamError> {
        self.replaced(self.theta, self.rho_lo.min(rho_hi), rho_hi, self.lambda)
    }
    pub fn with_lambda(self, lambda: f64) -> Result<Self, ParamError> {
        self.replaced(self.theta, self.rho_lo, self.rho_hi, lambda)
    }
    /// The four parameters re-validated, the minimum raw influence kept.
    fn replaced(self, theta: f64, rho_lo: f64, rho_hi: f64, lambda: f64) -> Result<Self, ParamError> {
        Self::new(theta, rho_lo, rho_hi, lambda).map(|p| Self { min_influence_m: self.min_influence_m, ..p })
    }
    /// With a new minimum raw influence (metres, finite and >= 0; 0 scores
    /// every audited agent, as the paper does).
    pub fn with_min_influence_m(self, min_influence_m: f64) -> Result<Self, ParamError> {
        if min_influence_m.is_finite() && min_influence_m >= 0.0 {
            Ok(Self { min_influence_m, ..self })
        } else {
            Err(ParamError::Negative { name: "min_influence_m", value: min_influence_m })
        }
    }
}

/// Which agents of a real frame the audit covers: those whose detection
/// score is at least `min_score` (in [0, 1]). The others stay in the scene
/// the planner sees but are neither ablated nor scored, as in the paper's
/// real-frame protocol ("those above a confidence of 0.25"). SpurGen audits
/// every agent ([`MinScore::ALL`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(transparent)]
pub struct MinScore(f64);

impl MinScore {
    /// Every agent is audited.
    pub const ALL: Self = Self(0.0);
    /// The paper's threshold for detected agents on real frames.
    pub const REAL_FRAMES: Self = Self(0.25);

    pub fn new(min_score: f64) -> Result<Self, ParamError> {
        if min_score.is_finite() && (0.0..=1.0).contains(&min_score) {
            Ok(Self(min_score))
        } else {
            Err(ParamError::NotUnit { name: "min_score", value: min_score })
        }
    }

    pub fn value(self) -> f64 {
        self.0
    }

    /// Whether an agent with this detection score is audited (at the
    /// threshold: yes).
    pub fn audits(self, score: f64) -> bool {
        score >= self.0
    }
}

impl Default for MinScore {
    /// The real-frame default, 0.25.
    fn default() -> Self {
        Self::REAL_FRAMES
    }
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn min_score_is_a_unit_interval_threshold_that_includes_its_value() {
        let m = MinScore::new(0.25).unwrap();
        assert!(m.audits(0.25) && m.audits(0.9) && !m.audits(0.249_999));
        assert!(MinScore::ALL.audits(0.0));
        for bad in [-0.1, 1.5, f64::NAN, f64::INFINITY] {
            assert!(MinScore::new(bad).unwrap_err().to_string().contains("min_score"), "{bad}");
        }
        assert_eq!(serde_json::to_string(&m).unwrap(), "0.25");
    }

    #[test]
    fn a_refusal_names_the_parameters_its_rule_is_about() {
        assert_eq!(AuditParams::new(2.0, 0.2, 0.6, 1.0).unwrap_err().names(), ["theta"]);
        assert_eq!(AuditParams::new(0.5, 0.7, 0.6, 1.0).unwrap_err().names(), ["rho_lo", "rho_hi"]);
        assert_eq!(AuditParams::new(0.5, 0.2, 0.6, -1.0).unwrap_err().names(), ["lambda"]);
        let python = AuditParams::new(0.5, 0.2, 0.6, -1.0).unwrap_err().named_as("lambda", "lambda_");
        assert_eq!(python.to_string(), "lambda_ must be a finite number >= 0, got -1");
        assert_eq!(AuditParams::new(2.0, 0.2, 0.6, 1.0).unwrap_err().named_as("lambda", "lambda_").names(), ["theta"]);
        assert_eq!(MinScore::new(2.0).unwrap_err().names(), ["min_score"]);
    }

    #[test]
    fn params_are_validated_with_the_rule_named() {
        assert!(AuditParams::new(0.5, 0.2, 0.6, 1.0).is_ok());
        let e = AuditParams::new(1.5, 0.2, 0.6, 1.0).unwrap_err();
        assert!(e.to_string().contains("theta"));
        assert!(matches!(AuditParams::new(0.5, 0.7, 0.6, 1.0), Err(ParamError::GateOrder { .. })));
        assert!(matches!(AuditParams::new(0.5, 0.2, 0.6, -1.0), Err(ParamError::Negative { .. })));
        assert!(AuditParams::new(f64::NAN, 0.2, 0.6, 1.0).is_err());
        assert!(AuditParams::new(0.5, 0.2, 0.6, f64::INFINITY).is_err());
    }

    #[test]
    fn the_influence_floor_is_validated_kept_and_half_open() {
        let p = AuditParams::default().with_min_influence_m(0.25).unwrap();
        assert!(p.scores(0.25) && p.scores(3.0) && !p.scores(0.249_999));
        // Replacing another parameter keeps the floor.
        assert_eq!(p.with_theta(0.4).unwrap().min_influence_m(), 0.25);
        assert_eq!(p.with_rho_hi(0.7).unwrap().min_influence_m(), 0.25);
        assert_eq!(p.with_lambda(2.0).unwrap().min_influence_m(), 0.25);
        for bad in [-0.1, f64::NAN, f64::INFINITY] {
            assert!(p.with_min_influence_m(bad).unwrap_err().to_string().contains("min_influence_m"), "{bad}");
        }
        let paper = p.with_min_influence_m(PAPER_MIN_INFLUENCE_M).unwrap();
        assert!(paper.scores(0.0));
    }

    #[test]
    fn the_gate_and_the_implausible_set_are_half_open() {
        let p = AuditParams::default();
        assert!(p.protects(0.6) && !p.protects(0.599_999));
        assert!(p.implausible(0.199_999) && !p.implausible(0.2));
    }
}
