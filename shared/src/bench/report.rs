//! The bench report as types: one seed's results ([`SeedReport`], as
//! [`crate::bench::experiments::run_seed`] fills it) and their twin over
//! seeds ([`BenchReport`]), in which every number is a [`Stat`], the mean
//! and the sample standard deviation over seeds.
//!
//! The JSON is the fixed contract of DESIGN.md section 2: a number `k` is
//! written as `k` (the mean) and `k_sd` (the sd) side by side, an undefined
//! number (`None`, NaN) as `k: null` alone, names and labels as the first
//! seed has them. Each report struct is declared once, with [`over_seeds!`],
//! which also declares its over-seeds twin, how it is computed, and how it
//! is written; the one exception is the largest correction, which is not
//! averaged but chosen: the best scene of all seeds ([`Correction::best`]).

use std::collections::BTreeMap;

use serde::Serialize;
use serde::ser::{SerializeMap, Serializer};

use crate::bench::paper::{PaperComparison, compare, paper_values};
use crate::stats::MeanSd;

/// A number over seeds: its mean and sample standard deviation over the
/// seeds where it is defined (finite). Undefined in every seed, it has a
/// NaN mean and is written as `null`; defined in fewer than two, its sd is
/// NaN (a sample sd needs two values) and `k_sd` is `null`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Stat {
    pub mean: f64,
    pub sd: f64,
}

impl Stat {
    fn undefined() -> Self {
        Self { mean: f64::NAN, sd: f64::NAN }
    }

    /// Mean and sd of the finite values; undefined when none is finite.
    fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let finite: Vec<f64> = values.into_iter().filter(|v| v.is_finite()).collect();
        match finite.len() {
            0 => Self::undefined(),
            1 => Self { mean: finite[0], sd: f64::NAN },
            _ => {
                let s = MeanSd::of(&finite);
                Self { mean: s.mean, sd: s.sd }
            }
        }
    }

    /// The sd where there is one, else 0: the half-width of an error bar.
    pub fn spread(&self) -> f64 {
        if self.sd.is_finite() { self.sd } else { 0.0 }
    }
}

/// How a per-seed value becomes its value over seeds.
pub trait OverSeeds {
    type Output;
    fn over_seeds(seeds: &[&Self]) -> Self::Output;
}

/// How a value over seeds is written into its parent's JSON object: one
/// entry `key`, or, for a number, `key` and `key_sd`.
pub trait Entries {
    fn entries<M: SerializeMap>(&self, key: &str, map: &mut M) -> Result<(), M::Error>;
}

impl OverSeeds for f64 {
    type Output = Stat;
    fn over_seeds(seeds: &[&Self]) -> Stat {
        Stat::of(seeds.iter().map(|v| **v))
    }
}

impl OverSeeds for usize {
    type Output = Stat;
    fn over_seeds(seeds: &[&Self]) -> Stat {
        Stat::of(seeds.iter().map(|v| **v as f64))
    }
}

/// `None` in every seed (a number that does not apply, as a `none` row's
/// precision) stays `None`.
impl OverSeeds for Option<f64> {
    type Output = Option<Stat>;
    fn over_seeds(seeds: &[&Self]) -> Option<Stat> {
        let stat = Stat::of(seeds.iter().filter_map(|v| **v));
        (!stat.mean.is_nan()).then_some(stat)
    }
}

impl OverSeeds for &'static str {
    type Output = &'static str;
    fn over_seeds(seeds: &[&Self]) -> &'static str {
        seeds.first().map_or("", |s| **s)
    }
}

impl<T: OverSeeds> OverSeeds for Vec<T> {
    type Output = Vec<T::Output>;
    fn over_seeds(seeds: &[&Self]) -> Vec<T::Output> {
        let len = seeds.first().map_or(0, |v| v.len());
        (0..len).map(|i| T::over_seeds(&seeds.iter().filter_map(|v| v.get(i)).collect::<Vec<_>>())).collect()
    }
}

impl<K: Ord + Clone + AsRef<str>, V: OverSeeds> OverSeeds for BTreeMap<K, V> {
    type Output = SeedMap<K, V::Output>;
    fn over_seeds(seeds: &[&Self]) -> SeedMap<K, V::Output> {
        let keys = seeds.first().map(|m| m.keys().cloned().collect::<Vec<_>>()).unwrap_or_default();
        SeedMap(keys.into_iter().map(|k| (k.clone(), V::over_seeds(&seeds.iter().filter_map(|m| m.get(&k)).collect::<Vec<_>>()))).collect())
    }
}

/// A map over seeds (its keys are data: noise levels, environments),
/// written as two maps with the same keys, `key` (the means) and `key_sd`
/// (the sds), so a reader that walks `key`'s entries meets only its data.
#[derive(Debug, Clone, PartialEq)]
pub struct SeedMap<K, V>(pub BTreeMap<K, V>);

/// One of a [`SeedMap`]'s two maps: the means (`null` where undefined), or
/// the sds of the defined entries.
struct Column<'a, K>(&'a BTreeMap<K, Stat>, fn(&Stat) -> Option<f64>);

impl<K: AsRef<str>> Serialize for Column<'_, K> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut map = serializer.serialize_map(None)?;
        for (k, v) in self.0 {
            map.serialize_entry(k.as_ref(), &(self.1)(v))?;
        }
        map.end()
    }
}

impl Entries for Stat {
    fn entries<M: SerializeMap>(&self, key: &str, map: &mut M) -> Result<(), M::Error> {
        if self.mean.is_nan() {
            return map.serialize_entry(key, &None::<f64>);
        }
        map.serialize_entry(key, &self.mean)?;
        map.serialize_entry(&format!("{key}_sd"), &self.sd.is_finite().then_some(self.sd))
    }
}

impl Entries for Option<Stat> {
    fn entries<M: SerializeMap>(&self, key: &str, map: &mut M) -> Result<(), M::Error> {
        self.unwrap_or_else(Stat::undefined).entries(key, map)
    }
}

/// Values written as one entry as they are.
macro_rules! single_entry {
    ($($t:ty),*) => {$(
        impl Entries for $t {
            fn entries<M: SerializeMap>(&self, key: &str, map: &mut M) -> Result<(), M::Error> {
                map.serialize_entry(key, self)
            }
        }
    )*};
}
single_entry!(&'static str, Option<Correction>);

impl<T: Serialize> Entries for Vec<T> {
    fn entries<M: SerializeMap>(&self, key: &str, map: &mut M) -> Result<(), M::Error> {
        map.serialize_entry(key, self)
    }
}

impl<K: AsRef<str>> Entries for SeedMap<K, Stat> {
    fn entries<M: SerializeMap>(&self, key: &str, map: &mut M) -> Result<(), M::Error> {
        let mean = |s: &Stat| (!s.mean.is_nan()).then_some(s.mean);
        map.serialize_entry(key, &Column(&self.0, mean))?;
        let defined: BTreeMap<&str, Stat> = self.0.iter().filter(|(_, s)| !s.mean.is_nan()).map(|(k, s)| (k.as_ref(), *s)).collect();
        map.serialize_entry(&format!("{key}_sd"), &Column(&defined, |s| s.sd.is_finite().then_some(s.sd)))
    }
}

/// Declares a per-seed report struct and its twin over seeds (`=> Twin`):
/// every field `f: T` becomes `f: <T as OverSeeds>::Output`, written as its
/// [`Entries`] in field order.
macro_rules! over_seeds {
    ($(
        $(#[$meta:meta])*
        pub struct $name:ident => $over:ident {
            $( $(#[$field_meta:meta])* pub $field:ident : $ty:ty ),* $(,)?
        }
    )*) => {$(
        $(#[$meta])*
        #[derive(Debug, Clone, Serialize)]
        pub struct $name {
            $( $(#[$field_meta])* pub $field: $ty ),*
        }

        #[doc = concat!("[`", stringify!($name), "`] over seeds: every number as its mean and sample sd.")]
        #[derive(Debug, Clone)]
        pub struct $over {
            $( $(#[$field_meta])* pub $field: <$ty as OverSeeds>::Output ),*
        }

        impl OverSeeds for $name {
            type Output = $over;
            fn over_seeds(seeds: &[&Self]) -> $over {
                $over { $( $field: OverSeeds::over_seeds(&seeds.iter().map(|s| &s.$field).collect::<Vec<_>>()) ),* }
            }
        }

        impl $over {
            /// Writes every field as entries of `map`.
            fn write_fields<M: SerializeMap>(&self, map: &mut M) -> Result<(), M::Error> {
                $( Entries::entries(&self.$field, stringify!($field), map)?; )*
                Ok(())
            }
        }

        impl Serialize for $over {
            fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
                let mut map = serializer.serialize_map(None)?;
                self.write_fields(&mut map)?;
                map.end()
            }
        }

        impl Entries for $over {
            fn entries<M: SerializeMap>(&self, key: &str, map: &mut M) -> Result<(), M::Error> {
                map.serialize_entry(key, self)
            }
        }
    )*};
}

over_seeds! {
    /// Every table of one seed, keyed as DESIGN.md section 2.
    pub struct SeedReport => SeedReportStats {
        pub composition: Composition,
        pub controlled: Controlled,
        pub probe: ProbeTable,
        pub matrix: Matrix,
        pub ablation: Ablation,
        pub sensitivity: Sensitivity,
        pub tcm: TcmReport,
        pub removal: RemovalTable,
        pub stability: StabilityTable,
    }

    /// Table I: the scene set's make-up (default planner, clean).
    pub struct Composition => CompositionStats {
        pub scenes: usize,
        pub agents: usize,
        pub spurious: usize,
        pub environments: BTreeMap<&'static str, usize>,
        pub categories: Vec<CategoryRow>,
    }

    pub struct CategoryRow => CategoryRowStats {
        pub name: &'static str,
        pub role: &'static str,
        pub count: usize,
        pub mean_rho: f64,
        pub mean_influence: f64,
    }

    /// Table II: flag quality per method, clean and under noise.
    pub struct Controlled => ControlledStats {
        pub methods: Vec<MethodRow>,
    }

    pub struct Prf => PrfStats {
        pub precision: f64,
        pub recall: f64,
        pub f1: f64,
    }

    pub struct MethodRow => MethodRowStats {
        pub name: &'static str,
        pub clean: Prf,
        /// F1 by noise level (`"0.5"`, ...).
        pub noise_f1: BTreeMap<String, f64>,
    }

    /// Table III: the three probes of the default planner.
    pub struct ProbeTable => ProbeTableStats {
        pub planner: &'static str,
        pub modules: Vec<ProbeRow>,
    }

    pub struct ProbeRow => ProbeRowStats {
        pub name: &'static str,
        pub csi_rho: f64,
        pub csi_gt: f64,
        pub csi_ins: f64,
        pub masked_pct: f64,
    }

    /// Table IV: every module in front of every planner.
    pub struct Matrix => MatrixStats {
        pub planners: Vec<MatrixPlanner>,
    }

    pub struct MatrixPlanner => MatrixPlannerStats {
        pub name: &'static str,
        pub modules: Vec<MatrixRow>,
    }

    pub struct MatrixRow => MatrixRowStats {
        pub name: &'static str,
        /// `None` for the no-module row: it flags nothing, so F1 is undefined.
        pub flag_f1: Option<f64>,
        pub precision: Option<f64>,
        pub recall: Option<f64>,
        pub csi_ins: f64,
        pub csi_rho: f64,
        pub csi_gt: f64,
        pub cri: f64,
        pub ccs: f64,
        pub masked_pct: f64,
    }

    /// Table VII: the signal-fusion ablation.
    pub struct Ablation => AblationStats {
        pub agents_per_population: usize,
        pub configs: Vec<AblationRow>,
    }

    pub struct AblationRow => AblationRowStats {
        pub name: &'static str,
        pub precision: f64,
        pub recall: f64,
        pub f1: f64,
        pub recall_global: f64,
        pub recall_local: f64,
    }

    /// Fig. 10: PCR's flag quality as one parameter moves.
    pub struct Sensitivity => SensitivityStats {
        pub theta: Vec<SweepPoint>,
        pub rho_hi: Vec<SweepPoint>,
        pub lambda: Vec<SweepPoint>,
    }

    pub struct SweepPoint => SweepPointStats {
        pub value: f64,
        pub f1: f64,
        pub precision: f64,
        pub recall: f64,
    }

    /// TCM's efficacy (Fig. 6 (b) and Fig. 7).
    pub struct TcmReport => TcmReportStats {
        pub csi_ins_base: f64,
        pub csi_ins_tcm: f64,
        pub inserted_flag_rate: f64,
        pub inserted_spurious_flag_rate: f64,
        /// `None` when no scene qualifies (nothing flagged, or no flag set
        /// purely spurious with a clean TCM plan): written as `null`.
        pub largest_correction: Option<Correction>,
        pub noise: Vec<TcmNoiseRow>,
    }

    pub struct TcmNoiseRow => TcmNoiseRowStats {
        pub noise: f64,
        pub csi_ins_base: f64,
        pub csi_ins_tcm: f64,
    }

    /// The same PCR flags under each removal operator.
    pub struct RemovalTable => RemovalTableStats {
        pub planner: &'static str,
        pub operators: Vec<RemovalRow>,
    }

    pub struct StabilityTable => StabilityTableStats {
        pub rows: Vec<StabilityRow>,
    }

    pub struct StabilityRow => StabilityRowStats {
        pub planner: &'static str,
        pub mode: &'static str,
        pub precision: f64,
        pub recall: f64,
        pub f1: f64,
        pub mean_sigma_spurious: f64,
        pub mean_sigma_other: f64,
        pub masked_pct: f64,
    }

    pub struct RemovalRow => RemovalRowStats {
        pub name: &'static str,
        pub csi_ins: f64,
        pub csi_gt: f64,
        pub cri: f64,
        pub ccs: f64,
    }
}

/// The scene with the largest plan correction under TCM, among scenes whose
/// flags are all spurious by construction and whose TCM plan reaches no
/// in-corridor agent ([`crate::method::correction::largest_correction`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Correction {
    /// Progress of the base plan over the horizon (final x), metres.
    pub base_m: f64,
    /// Progress of the TCM plan, metres.
    pub tcm_m: f64,
    pub seed: u64,
    pub scene: usize,
    pub flagged: usize,
}

impl Correction {
    /// Progress gained, metres.
    pub fn gain_m(&self) -> f64 {
        self.tcm_m - self.base_m
    }

    /// Of several seeds' results, the one whose correction gained most (the
    /// last of equal gains); `None` when no seed has one.
    pub fn best_by<T>(items: &[T], correction: impl Fn(&T) -> Option<&Correction>) -> Option<&T> {
        items
            .iter()
            .filter_map(|item| correction(item).map(|c| (item, c.gain_m())))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(item, _)| item)
    }
}

/// Over seeds the largest correction is not averaged but chosen: the best
/// of the seeds that have one, `None` when none has.
impl OverSeeds for Option<Correction> {
    type Output = Option<Correction>;
    fn over_seeds(seeds: &[&Self]) -> Option<Correction> {
        Correction::best_by(seeds, |c| c.as_ref()).and_then(|c| **c)
    }
}

/// The settings a report was computed with (its `config` key).
#[derive(Debug, Clone, Serialize)]
pub struct ReportConfig {
    pub seeds: usize,
    pub seed_base: u64,
    pub scenes: usize,
    pub theta: f64,
    pub rho_lo: f64,
    pub rho_hi: f64,
    pub lambda: f64,
    pub removal: &'static str,
    /// The sigma mode of every table but the sigma-modes one.
    pub stability: &'static str,
    /// The physics prior's reach: `closing` (the default), `speed` or `fixed`
    /// (60 m and 4 s at every speed).
    pub reach: &'static str,
    /// The minimum raw influence (m) below which an agent is not scored.
    pub min_influence_m: f64,
    pub noise_levels: [f64; 3],
}

impl ReportConfig {
    /// Where this run's settings are not the paper's protocol, each as
    /// `name value (paper: value)`. The paper's: 400 scenes and five seeds
    /// (Sec. V-A; which seeds it does not say), theta 0.5, rho_lo 0.2,
    /// rho_hi 0.6 (its defaults, Sec. IV), lambda 1 (ours: the paper sweeps
    /// it and reports no effect on SpurGen), null removal, sigma none (its
    /// single-frame protocol), the fixed 60 m / 4 s prior and every agent
    /// scored (no minimum raw influence; our defaults differ there, issue 14).
    pub fn departures_from_paper(&self) -> Vec<String> {
        let mut out = Vec::new();
        // Fewer scenes or seeds move every count and widen every spread:
        // a difference from the paper's numbers is then no finding.
        for (name, ours, paper) in [("scenes", self.scenes, 400), ("seeds", self.seeds, 5)] {
            if ours != paper {
                out.push(format!("{name} {ours} (paper: {paper})"));
            }
        }
        let mut number = |name: &str, ours: f64, paper: f64| {
            if (ours - paper).abs() > 1e-12 {
                out.push(format!("{name} {ours} (paper: {paper})"));
            }
        };
        number("theta", self.theta, 0.5);
        number("rho_lo", self.rho_lo, 0.2);
        number("rho_hi", self.rho_hi, 0.6);
        number("lambda", self.lambda, 1.0);
        number("min_influence_m", self.min_influence_m, 0.0);
        for (name, ours, paper) in
            [("removal", self.removal, "null"), ("stability", self.stability, "none"), ("reach", self.reach, "fixed")]
        {
            if ours != paper {
                out.push(format!("{name} {ours} (paper: {paper})"));
            }
        }
        out
    }
}

/// The cost of a run on the machine that ran it (its `timing` key): the
/// one part of a report that differs run to run.
#[derive(Debug, Clone, Serialize)]
pub struct Timing {
    pub agents_audited: usize,
    pub audit_ns_per_agent: f64,
    pub total_s: f64,
    pub threads: usize,
}

/// `cadet bench --format json`: the settings, every table as mean and sd
/// over seeds, and (from the CLI only) the timing.
#[derive(Debug, Clone)]
pub struct BenchReport {
    pub config: ReportConfig,
    pub results: SeedReportStats,
    /// The paper's numbers beside ours; `None` until [`BenchReport::with_paper`].
    pub paper: Option<PaperComparison>,
    pub timing: Option<Timing>,
}

impl BenchReport {
    /// The report with its `paper` block: every value of
    /// `shared/data/paper-values.json` looked up in this report's JSON.
    pub fn with_paper(mut self) -> Result<Self, serde_json::Error> {
        self.paper = None;
        let json = serde_json::to_value(&self)?;
        let mut paper = compare(&paper_values()?, &json);
        paper.departures = self.config.departures_from_paper();
        self.paper = Some(paper);
        Ok(self)
    }
}

impl Serialize for BenchReport {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut map = serializer.serialize_map(None)?;
        map.serialize_entry("config", &self.config)?;
        self.results.write_fields(&mut map)?;
        if let Some(paper) = &self.paper {
            map.serialize_entry("paper", paper)?;
        }
        if let Some(timing) = &self.timing {
            map.serialize_entry("timing", timing)?;
        }
        map.end()
    }
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    over_seeds! {
        pub struct Row => RowStats {
            pub name: &'static str,
            pub x: f64,
            pub n: usize,
            pub maybe: Option<f64>,
            pub by_level: BTreeMap<String, f64>,
        }
    }

    fn row(x: f64, n: usize, maybe: Option<f64>) -> Row {
        Row { name: "a", x, n, maybe, by_level: [("0.5".to_string(), x), ("1.0".to_string(), 2.0 * x)].into() }
    }

    #[test]
    fn numbers_become_mean_and_sd_side_by_side() {
        let (a, b) = (row(1.0, 3, None), row(3.0, 5, None));
        let stats = Row::over_seeds(&[&a, &b]);
        assert_eq!(stats.x, Stat { mean: 2.0, sd: libm::sqrt(2.0) });
        let json = serde_json::to_string(&stats).unwrap();
        let sd = libm::sqrt(2.0);
        assert_eq!(
            json,
            format!(
                r#"{{"name":"a","x":2.0,"x_sd":{sd},"n":4.0,"n_sd":{sd},"maybe":null,"by_level":{{"0.5":2.0,"1.0":4.0}},"by_level_sd":{{"0.5":{sd},"1.0":{}}}}}"#,
                2.0 * sd
            )
        );
    }

    #[test]
    fn one_seed_has_no_spread_and_undefined_numbers_stay_undefined() {
        let a = row(f64::NAN, 2, Some(0.5));
        let stats = Row::over_seeds(&[&a]);
        assert!(stats.x.mean.is_nan());
        let maybe = stats.maybe.unwrap();
        assert!(maybe.mean == 0.5 && maybe.sd.is_nan() && maybe.spread() == 0.0, "a sample sd needs two seeds: {maybe:?}");
        let json = serde_json::to_string(&stats).unwrap();
        assert!(
            json.contains(
                r#""x":null,"n":2.0,"n_sd":null,"maybe":0.5,"maybe_sd":null,"by_level":{"0.5":null,"1.0":null},"by_level_sd":{}"#
            ),
            "{json}"
        );
        // Undefined in one seed of two: the other seed's value, without a spread.
        let b = row(3.0, 4, None);
        let stats = Row::over_seeds(&[&a, &b]);
        assert_eq!(stats.x.mean, 3.0);
        assert_eq!(stats.maybe.map(|m| m.mean), Some(0.5));
        assert_eq!(Row::over_seeds(&[&b, &b]).maybe, None, "None in every seed stays None");
    }

    #[test]
    fn a_report_names_every_setting_that_is_not_the_papers() {
        let config = |theta, min_influence_m, stability, reach| ReportConfig {
            seeds: 5,
            seed_base: 7,
            scenes: 400,
            theta,
            rho_lo: 0.2,
            rho_hi: 0.6,
            lambda: 1.0,
            removal: "null",
            stability,
            reach,
            min_influence_m,
            noise_levels: [0.5, 1.0, 1.5],
        };
        assert!(config(0.5, 0.0, "none", "fixed").departures_from_paper().is_empty());
        assert_eq!(
            config(0.3, 1.0, "class", "closing").departures_from_paper(),
            ["theta 0.3 (paper: 0.5)", "min_influence_m 1 (paper: 0)", "stability class (paper: none)", "reach closing (paper: fixed)"]
        );
        let small = ReportConfig { seeds: 1, scenes: 30, ..config(0.5, 0.0, "none", "fixed") };
        assert_eq!(
            small.departures_from_paper(),
            ["scenes 30 (paper: 400)", "seeds 1 (paper: 5)"],
            "the seed base is not the paper's to say"
        );
    }

    #[test]
    fn the_best_correction_is_chosen_not_averaged() {
        let c = |tcm_m, seed| Correction { base_m: 10.0, tcm_m, seed, scene: 1, flagged: 2 };
        let (a, b, d) = (Some(c(12.0, 0)), Some(c(15.0, 1)), Some(c(15.0, 2)));
        assert_eq!(Option::<Correction>::over_seeds(&[&a, &b, &d]).map(|c| c.seed), Some(2), "the last of equal gains, as max_by");
        assert_eq!(Option::<Correction>::over_seeds(&[&a]), a);
        // A seed without a qualifying scene is passed over, not read as a 0 m gain.
        assert_eq!(Option::<Correction>::over_seeds(&[&None, &a, &None]), a);
        assert_eq!(Option::<Correction>::over_seeds(&[&None, &None]), None, "no seed has one: undefined, not a made-up scene 0");
    }
}
