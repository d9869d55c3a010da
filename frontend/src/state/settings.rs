//! The workbench's settings and their URL query form.
//!
//! Every control of the page is one field here, and the whole struct is
//! written to the URL query on every change, so a view can be shared and
//! reloaded. Parsing never turns bad input into a number: a value that does
//! not parse, or breaks a rule of the core (theta outside [0, 1], rho_lo >
//! rho_hi), falls back to the default and yields a [`Notice`] the page shows.

use cadet_core::AuditParams;
use cadet_core::bench::experiments::BenchConfig;
use cadet_core::bench::mock_planner::PlannerVariant;
use cadet_core::bench::spurgen::Environment;
use cadet_core::method::criteria::Criterion;
use cadet_core::method::stability::StabilityMode;
use cadet_core::method::tcm::RemovalOperator;

/// Largest scene count the page accepts (the audit is linear in it).
pub const MAX_SCENES: usize = 2000;
/// Largest seed count (the tables run every experiment once per seed).
pub const MAX_SEEDS: usize = 5;
/// Largest perception noise level sigma (metres).
pub const MAX_NOISE: f64 = 2.0;

/// Which environments the plane and the scene list show.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EnvFilter {
    All,
    Only(Environment),
}

impl EnvFilter {
    pub fn name(self) -> &'static str {
        match self {
            Self::All => "all",
            Self::Only(e) => e.name(),
        }
    }
    pub fn from_name(name: &str) -> Option<Self> {
        if name == "all" { Some(Self::All) } else { Environment::from_name(name).map(Self::Only) }
    }
    pub fn admits(self, e: Environment) -> bool {
        match self {
            Self::All => true,
            Self::Only(only) => only == e,
        }
    }
    pub const ALL: [EnvFilter; 4] =
        [Self::All, Self::Only(Environment::Sunny), Self::Only(Environment::Rain), Self::Only(Environment::Night)];
}

/// The scene and agent the scene view and the inspector show.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Selection {
    /// Index into the workspace's flat scene list.
    pub scene: usize,
    pub agent: Option<usize>,
}

/// Every setting of the page.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    pub seed: u64,
    pub seeds: usize,
    pub scenes: usize,
    pub env: EnvFilter,
    pub planner: PlannerVariant,
    pub noise: f64,
    pub params: AuditParams,
    pub removal: RemovalOperator,
    /// How sigma is estimated (`rerender` audits every scene once per environment).
    pub stability: StabilityMode,
    pub criterion: Criterion,
    pub selection: Selection,
}

impl Default for Settings {
    /// The bench's defaults, one seed (the page recomputes on every change).
    fn default() -> Self {
        Self {
            seed: 0,
            seeds: 1,
            scenes: 400,
            env: EnvFilter::All,
            planner: PlannerVariant::Default,
            noise: 0.0,
            params: AuditParams::default(),
            removal: RemovalOperator::Null,
            stability: StabilityMode::None,
            criterion: Criterion::Pcr,
            selection: Selection { scene: 0, agent: None },
        }
    }
}

/// A setting of the URL that was not used, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Notice(pub String);

/// What needs a new generate-and-audit when it changes (everything else is
/// re-thresholding or re-planning of kept audits).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GenKey {
    pub seed: u64,
    pub seeds: usize,
    pub scenes: usize,
    pub planner: PlannerVariant,
    pub noise: f64,
    pub stability: StabilityMode,
}

impl Settings {
    pub fn gen_key(&self) -> GenKey {
        GenKey {
            seed: self.seed,
            seeds: self.seeds,
            scenes: self.scenes,
            planner: self.planner,
            noise: self.noise,
            stability: self.stability,
        }
    }

    /// The bench configuration whose tables the page shows (`cadet bench
    /// --seeds S --seed-base B --scenes N --theta ... --removal R`).
    pub fn bench_config(&self) -> Result<BenchConfig, cadet_core::ParamError> {
        Ok(BenchConfig::new(self.seeds, self.seed, self.scenes, self.params, self.removal)?.with_stability(self.stability))
    }

    /// The `cadet bench` command line that prints the same tables.
    pub fn bench_command(&self) -> String {
        let p = &self.params;
        format!(
            "cadet bench --format json --seeds {} --seed-base {} --scenes {} --theta {} --rho-lo {} --rho-hi {} --lambda {} --removal {} --stability {}",
            self.seeds,
            self.seed,
            self.scenes,
            p.theta(),
            p.rho_lo(),
            p.rho_hi(),
            p.lambda(),
            self.removal.name(),
            self.stability.name()
        )
    }

    /// The settings as a URL query (without the leading `?`).
    pub fn to_query(&self) -> String {
        let p = &self.params;
        let mut q = format!(
            "seed={}&seeds={}&scenes={}&env={}&planner={}&noise={}&theta={}&rho_lo={}&rho_hi={}&lambda={}&removal={}&stability={}&criterion={}&scene={}",
            self.seed,
            self.seeds,
            self.scenes,
            self.env.name(),
            self.planner.name(),
            self.noise,
            p.theta(),
            p.rho_lo(),
            p.rho_hi(),
            p.lambda(),
            self.removal.name(),
            self.stability.name(),
            self.criterion.name(),
            self.selection.scene
        );
        if let Some(a) = self.selection.agent {
            q = format!("{q}&agent={a}");
        }
        q
    }

    /// Parses a URL query (with or without `?`). Unknown keys, values that
    /// do not parse and values the core rejects each give a notice; the
    /// setting keeps its default.
    pub fn from_query(query: &str) -> (Self, Vec<Notice>) {
        let mut s = Self::default();
        let mut notices = Vec::new();
        let d = AuditParams::default();
        let (mut theta, mut rho_lo, mut rho_hi, mut lambda) = (d.theta(), d.rho_lo(), d.rho_hi(), d.lambda());
        let mut seen: Vec<&str> = Vec::new();
        for pair in query.trim_start_matches('?').split('&').filter(|p| !p.is_empty()) {
            let (key, raw) = pair.split_once('=').unwrap_or((pair, ""));
            let value = decode(raw);
            if seen.contains(&key) {
                notices.push(Notice(format!("{key} is given more than once: the last, {value:?}, is used")));
            } else {
                seen.push(key);
            }
            let mut bad = |rule: &str| notices.push(Notice(format!("{key}={value:?} ignored: {rule}; using the default")));
            match key {
                // The seed field's range: a page number holds u32 exactly.
                "seed" => match value.parse::<u64>() {
                    Ok(v) if u32::try_from(v).is_ok() => s.seed = v,
                    _ => bad(&format!("expected a whole number from 0 to {}", u32::MAX)),
                },
                "seeds" => match value.parse::<usize>() {
                    Ok(v) if (1..=MAX_SEEDS).contains(&v) => s.seeds = v,
                    _ => bad(&format!("expected a whole number from 1 to {MAX_SEEDS}")),
                },
                "scenes" => match value.parse::<usize>() {
                    Ok(v) if (3..=MAX_SCENES).contains(&v) => s.scenes = v,
                    _ => bad(&format!("expected a whole number from 3 to {MAX_SCENES}")),
                },
                "env" => match EnvFilter::from_name(&value) {
                    Some(e) => s.env = e,
                    None => bad(&expected_one_of(EnvFilter::ALL.map(EnvFilter::name))),
                },
                "planner" => match PlannerVariant::from_name(&value) {
                    Some(p) => s.planner = p,
                    None => bad(&expected_one_of(PlannerVariant::ALL.map(PlannerVariant::name))),
                },
                "noise" => match value.parse::<f64>() {
                    Ok(v) if v.is_finite() && (0.0..=MAX_NOISE).contains(&v) => s.noise = v,
                    _ => bad(&format!("expected a number from 0 to {MAX_NOISE}")),
                },
                "theta" | "rho_lo" | "rho_hi" => match value.parse::<f64>() {
                    Ok(v) if v.is_finite() && (0.0..=1.0).contains(&v) => match key {
                        "theta" => theta = v,
                        "rho_lo" => rho_lo = v,
                        _ => rho_hi = v,
                    },
                    _ => bad("expected a number in [0, 1]"),
                },
                "lambda" => match value.parse::<f64>() {
                    Ok(v) if v.is_finite() && v >= 0.0 => lambda = v,
                    _ => bad("expected a number >= 0"),
                },
                "removal" => match RemovalOperator::from_name(&value) {
                    Some(r) => s.removal = r,
                    None => bad(&expected_one_of(RemovalOperator::ALL.map(RemovalOperator::name))),
                },
                "stability" => match StabilityMode::from_name(&value) {
                    Some(m) => s.stability = m,
                    None => bad(&expected_one_of(StabilityMode::ALL.map(StabilityMode::name))),
                },
                "criterion" => match Criterion::from_name(&value) {
                    Some(c) => s.criterion = c,
                    None => bad(&expected_one_of(Criterion::ALL.map(Criterion::name))),
                },
                "scene" => match value.parse::<usize>() {
                    Ok(v) => s.selection.scene = v,
                    Err(_) => bad("expected a scene number"),
                },
                "agent" => match value.parse::<usize>() {
                    Ok(v) => s.selection.agent = Some(v),
                    Err(_) => bad("expected an agent number"),
                },
                "page" => notices.push(Notice(format!("page={value:?} ignored: the pages are the workbench (no page=) and page=audit"))),
                _ => notices.push(Notice(format!("unknown setting {key:?} ignored"))),
            }
        }
        match AuditParams::new(theta, rho_lo, rho_hi, lambda) {
            Ok(p) => s.params = p,
            Err(e) => notices.push(Notice(format!("{e}; using the default theta, rho_lo, rho_hi and lambda"))),
        }
        (s, notices)
    }
}

/// A choice's rule in a notice, its names taken from the choice itself.
fn expected_one_of<const N: usize>(names: [&str; N]) -> String {
    format!("expected one of {}", names.join(", "))
}

/// Percent-decoding of a query value (`+` is a space).
fn decode(raw: &str) -> String {
    let bytes = raw.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        match bytes[i] {
            b'+' => out.push(b' '),
            b'%' if i + 2 < bytes.len() => {
                let hex = std::str::from_utf8(&bytes[i + 1..i + 3]).ok().and_then(|h| u8::from_str_radix(h, 16).ok());
                if let Some(b) = hex {
                    out.push(b);
                    i += 3;
                    continue;
                }
                out.push(b'%');
            }
            b => out.push(b),
        }
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn round_trip_through_the_query() {
        let s = Settings {
            seed: 7,
            seeds: 2,
            scenes: 120,
            env: EnvFilter::Only(Environment::Night),
            planner: PlannerVariant::Strong,
            noise: 0.5,
            params: AuditParams::new(0.35, 0.1, 0.7, 1.5).unwrap(),
            removal: RemovalOperator::Prototype,
            stability: StabilityMode::Rerender,
            criterion: Criterion::InfluenceOnly,
            selection: Selection { scene: 12, agent: Some(3) },
        };
        let (back, notices) = Settings::from_query(&format!("?{}", s.to_query()));
        assert!(notices.is_empty(), "{notices:?}");
        assert_eq!(back, s);
    }

    #[test]
    fn bad_values_fall_back_with_a_notice_never_to_zero() {
        let (s, notices) = Settings::from_query("theta=abc&scenes=0&planner=huge&noise=-1&x=1&stability=sometimes");
        assert_eq!(s.params.theta(), 0.5);
        assert_eq!(s.scenes, 400);
        assert_eq!(s.planner, PlannerVariant::Default);
        assert_eq!(s.noise, 0.0);
        assert_eq!(s.stability, StabilityMode::None);
        assert_eq!(notices.len(), 6, "{notices:?}");
        assert!(notices[0].0.contains("theta"));
        assert!(notices.iter().any(|n| n.0.contains("expected one of weak, default, strong, causal-heavy")), "{notices:?}");
        assert!(notices.iter().any(|n| n.0.contains("expected one of none, class, rerender")), "{notices:?}");
        // The seed field's range holds for a link too; a bad page is named as one.
        let (s, notices) = Settings::from_query("seed=99999999999&page=bogus");
        assert_eq!(s.seed, Settings::default().seed);
        assert!(notices[0].0.contains("expected a whole number from 0 to 4294967295"), "{notices:?}");
        assert!(notices[1].0.contains("the pages are the workbench (no page=) and page=audit"), "{notices:?}");
        assert_eq!(Settings::from_query("seed=4294967295").0.seed, 4_294_967_295);
    }

    #[test]
    fn a_gate_out_of_order_is_rejected_by_the_core_rule() {
        let (s, notices) = Settings::from_query("rho_lo=0.8&rho_hi=0.3");
        assert_eq!(s.params, AuditParams::default());
        assert_eq!(notices.len(), 1);
        assert!(notices[0].0.contains("rho_lo"));
    }

    #[test]
    fn a_setting_given_twice_is_named_and_the_last_used() {
        let (s, notices) = Settings::from_query("theta=0.3&theta=0.9");
        assert_eq!(s.params.theta(), 0.9);
        assert_eq!(notices.len(), 1);
        assert!(notices[0].0.contains("theta is given more than once: the last, \"0.9\", is used"), "{notices:?}");
    }

    #[test]
    fn percent_decoding() {
        assert_eq!(decode("a%20b+c"), "a b c");
        assert_eq!(decode("100%"), "100%");
    }
}
