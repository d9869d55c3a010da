//! One function per synthetic table and figure of the paper (Sec. VI), each
//! per seed ([`run_seed`]), and [`aggregate`] for the mean and standard
//! deviation over seeds (the typed [`BenchReport`] of
//! [`crate::bench::report`], keyed as DESIGN.md section 2).

use std::collections::BTreeMap;

use rand::Rng;
use serde::Serialize;
use thiserror::Error;

use crate::bench::mock_planner::{MockPlanner, PlannerVariant};
use crate::bench::probe::{Flagged, ProbeScores, masked_plan, probe_module};
use crate::bench::report::{
    Ablation, AblationRow, BenchReport, CategoryRow, Composition, Controlled, Correction, Matrix, MatrixPlanner, MatrixRow, MethodRow,
    OverSeeds, Prf, ProbeRow, ProbeTable, RemovalRow, RemovalTable, ReportConfig, SeedReport, Sensitivity, StabilityRow, StabilityTable,
    SweepPoint, TcmNoiseRow, TcmReport,
};
use crate::bench::session::{AuditedSet, audit_set};
use crate::bench::spurgen::{
    Category, Environment, N_ENVIRONMENTS, PLAN_DT_S, Placement, Role, SpurGenConfig, SpurScene, check_scene_count, generate, stream_rng,
    with_environment_shift, with_inserted_object,
};
use crate::method::correction::{CorrectionCandidate, PlanCorrection, largest_correction as largest_clean};
use crate::method::criteria::{Criterion, flags, random_k};
use crate::method::influence::FrameAudit;
use crate::method::pcr::pcr_score;
use crate::method::physics::{LANE_HALF_WIDTH_M, PhysicsParams, Reach};
use crate::method::stability::StabilityMode;
use crate::method::tcm::{Masking, RemovalOperator};
use crate::metrics::FlagCounts;
use crate::params::{AuditParams, ParamError};
use crate::planner::PlanError;
use crate::scene::EGO_BOX;

/// Noise levels of the sweep (sigma).
pub const NOISE_LEVELS: [f64; 3] = [0.5, 1.0, 1.5];
pub const THETA_SWEEP: [f64; 5] = [0.3, 0.4, 0.5, 0.6, 0.7];
pub const RHO_HI_SWEEP: [f64; 5] = [0.4, 0.5, 0.6, 0.7, 0.8];
pub const LAMBDA_SWEEP: [f64; 5] = [0.0, 0.5, 1.0, 1.5, 2.0];
/// Agents per population of the signal-fusion ablation (paper Table VII: 500 each).
pub const ABLATION_POPULATION: usize = 500;

#[derive(Debug, Error)]
pub enum BenchError {
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error("planner failed: {0}")]
    Plan(#[from] PlanError),
    #[error("the paper's values (shared/data/paper-values.json) do not parse: {0}")]
    Paper(String),
}

/// The most seeds one bench run takes (each seed's report is kept until
/// the aggregate).
pub const MAX_SEEDS: usize = 10_000;

/// Validated bench settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BenchConfig {
    seeds: usize,
    seed_base: u64,
    scenes: usize,
    params: AuditParams,
    removal: RemovalOperator,
    stability: StabilityMode,
    reach: Reach,
}

impl BenchConfig {
    pub fn new(seeds: usize, seed_base: u64, scenes: usize, params: AuditParams, removal: RemovalOperator) -> Result<Self, ParamError> {
        if seeds == 0 {
            return Err(ParamError::TooSmall { name: "seeds", value: seeds, min: 1 });
        }
        if scenes < 3 {
            // Fewer than one scene per environment leaves sigma and the
            // invariance test undefined.
            return Err(ParamError::TooSmall { name: "scenes", value: scenes, min: 3 });
        }
        if seeds > MAX_SEEDS {
            return Err(ParamError::TooLarge { name: "seeds", value: seeds, max: MAX_SEEDS });
        }
        let scenes = check_scene_count(scenes)?;
        // Seeds are seed_base, seed_base + 1, ...: past 2^64 - 1 they would
        // wrap to 0 and repeat another run's scenes.
        if seed_base > ParamError::max_seed_base(seeds) {
            return Err(ParamError::SeedRange { seed_base, seeds });
        }
        Ok(Self { seeds, seed_base, scenes, params, removal, stability: StabilityMode::None, reach: Reach::default() })
    }
    /// The same settings with sigma estimated in `mode` (default `none`,
    /// the paper's single-frame protocol).
    #[must_use]
    pub fn with_stability(mut self, mode: StabilityMode) -> Self {
        self.stability = mode;
        self
    }
    pub fn stability(&self) -> StabilityMode {
        self.stability
    }
    /// The same settings with the prior's reach (default: closing,
    /// the method's default everywhere; `fixed`: 60 m and 4 s at every speed).
    #[must_use]
    pub fn with_reach(mut self, reach: Reach) -> Self {
        self.reach = reach;
        self
    }
    pub fn reach(&self) -> Reach {
        self.reach
    }
    /// The physics prior every audit of the bench uses.
    pub fn physics(&self) -> PhysicsParams {
        PhysicsParams::default().with_reach(self.reach)
    }
    pub fn seeds(&self) -> usize {
        self.seeds
    }
    pub fn seed_base(&self) -> u64 {
        self.seed_base
    }
    pub fn scenes(&self) -> usize {
        self.scenes
    }
    pub fn params(&self) -> &AuditParams {
        &self.params
    }
    pub fn removal(&self) -> RemovalOperator {
        self.removal
    }
    /// The seeds the bench runs, in order.
    pub fn seed_list(&self) -> Vec<u64> {
        // In range: `new` checked that the last seed does not overflow.
        (0..self.seeds as u64).map(|k| self.seed_base + k).collect()
    }
}

/// The criteria of the controlled comparison (Table II), in its order.
pub const COMPARED_CRITERIA: [Criterion; 6] = [
    Criterion::InfluenceOnly,
    Criterion::PhysicsOnly,
    Criterion::InvarianceOnly,
    Criterion::RandomK,
    Criterion::ConfidenceK,
    Criterion::Pcr,
];

/// Flag counts of `flags` against the set's construction ground truth.
pub fn flag_counts(set: &AuditedSet, flags: &[Vec<bool>]) -> FlagCounts {
    let mut c = FlagCounts::default();
    for (scene, f) in set.scenes.iter().zip(flags) {
        for (&flagged, t) in f.iter().zip(&scene.truth) {
            c.add(flagged, t.role == Role::Spurious);
        }
    }
    c
}

/// Each agent of a re-render named by its index in the original scene
/// (`index`: [`with_environment_shift`]'s map, original -> render); the trees a render
/// adds get identities after the original agents.
fn render_identities(index: &[Option<usize>], rendered: usize) -> Vec<u64> {
    let mut identities: Vec<Option<u64>> = vec![None; rendered];
    for (original, slot) in index.iter().enumerate() {
        if let Some(id) = slot.and_then(|j| identities.get_mut(j)) {
            *id = Some(original as u64);
        }
    }
    let mut next_fresh = index.len() as u64;
    identities
        .into_iter()
        .map(|id| {
            id.unwrap_or_else(|| {
                next_fresh += 1;
                next_fresh - 1
            })
        })
        .collect()
}

/// The random-k control's seed for a bench seed (fixed, so the control is
/// reproducible; any constant works).
pub fn random_k_seed(seed: u64) -> u64 {
    seed ^ 0xA11C_E5ED
}

// ---------------------------------------------------------------- figure data

/// What the figures draw beyond the tables (not part of the JSON).
#[derive(Debug, Clone)]
pub struct FigureData {
    pub params: AuditParams,
    /// The prior the audit used (the scenes draw its corridor).
    pub physics: PhysicsParams,
    /// Every agent of the first seed's clean default-planner audit.
    pub plane: Vec<PlanePoint>,
    /// A representative scene of the first seed.
    pub example: SceneView,
    /// The largest-correction scene (over all seeds).
    pub largest: Option<SceneView>,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct PlanePoint {
    pub category: Category,
    pub role: Role,
    pub influence: f64,
    pub rho: f64,
    pub flagged: bool,
    pub protected: bool,
}

/// A scene with its audit and its base and TCM plans.
#[derive(Debug, Clone)]
pub struct SceneView {
    pub seed: u64,
    pub scene: SpurScene,
    pub frame: FrameAudit,
    pub tcm_plan: Vec<[f64; 2]>,
}

/// A seed's tables and figure data.
#[derive(Debug, Clone)]
pub struct SeedOutput {
    pub seed: u64,
    pub report: SeedReport,
    pub figures: FigureData,
    pub agents_audited: usize,
}

// ---------------------------------------------------------------- one seed

/// Runs every synthetic experiment for one seed.
pub fn run_seed(config: &BenchConfig, seed: u64) -> Result<SeedOutput, BenchError> {
    let physics = config.physics();
    let params = *config.params();
    let clean_config = SpurGenConfig::clean(config.scenes(), seed);
    let clean = generate(&clean_config);
    let default_planner = MockPlanner::new(PlannerVariant::Default);

    let mut matrix = Vec::new();
    let mut default_rows: BTreeMap<&'static str, ProbeScores> = BTreeMap::new();
    let mut default_set = None;
    let mut removal_rows = Vec::new();
    let mut stability_rows = Vec::new();
    let mut agents_audited = 0;
    let mode = config.stability();
    for variant in PlannerVariant::ALL {
        let planner = MockPlanner::new(variant);
        // The clean set with its re-renders, so every sigma mode can be
        // reported side by side; then scored in the bench's mode.
        let mut set = audit_set(&planner, clean.clone(), &physics, &params, StabilityMode::Rerender, seed)?;
        stability_rows.extend(stability_modes(&set, &params, variant));
        set.restabilize(mode, &params);
        let plus_scenes: Vec<SpurScene> = clean.iter().map(|s| with_inserted_object(s, &clean_config)).collect();
        let plus = audit_set(&planner, plus_scenes, &physics, &params, mode, seed)?;
        let (shifted_scenes, shifted_identities): (Vec<SpurScene>, Vec<Vec<u64>>) = clean
            .iter()
            .map(|s| {
                let (render, index) = with_environment_shift(s, seed);
                let identities = render_identities(&index, render.truth.len());
                (render, identities)
            })
            .unzip();
        let shifted = audit_set(&planner, shifted_scenes, &physics, &params, mode, seed)?;
        agents_audited += set.agents_ablated + plus.agents_ablated + shifted.agents_ablated;
        let substitutes = set.substitutes(&planner, seed);
        let masking = Masking { operator: config.removal(), substitutes: &substitutes };
        // A criterion's flags on the clean, augmented and shifted sets, and
        // every probe of the module that masks them.
        let probe = |criterion: Criterion, random_seed: u64, masking: &Masking<'_>| -> Result<ProbeScores, PlanError> {
            let f = flags(criterion, &set.frames, &params, N_ENVIRONMENTS, random_seed);
            // One seed for the three sets: random-k's ranks are per frame
            // and agent (the inserted object is appended, so indices name
            // the agents; a re-render's dropped trees shift them), so its
            // probes compare under the same intervention.
            let f_plus = flags(criterion, &plus.frames, &params, N_ENVIRONMENTS, random_seed);
            let f_shift = match criterion {
                Criterion::RandomK => random_k(&shifted.frames, random_seed, &shifted_identities),
                _ => flags(criterion, &shifted.frames, &params, N_ENVIRONMENTS, random_seed),
            };
            let original = Flagged { set: &set, flags: &f };
            let shift = Some(Flagged { set: &shifted, flags: &f_shift });
            Ok(probe_module(&planner, original, Flagged { set: &plus, flags: &f_plus }, shift, &params, masking)?.scores())
        };
        let mut rows = Vec::new();
        for criterion in Criterion::ALL {
            let s = probe(criterion, random_k_seed(seed), &masking)?;
            let has_flags = criterion != Criterion::None;
            rows.push(MatrixRow {
                name: criterion.name(),
                flag_f1: has_flags.then_some(s.flag_f1),
                precision: has_flags.then_some(s.precision),
                recall: has_flags.then_some(s.recall),
                csi_ins: s.csi_ins,
                csi_rho: s.csi_rho,
                csi_gt: s.csi_gt,
                cri: s.cri,
                ccs: s.ccs,
                masked_pct: s.masked_pct,
            });
            if variant == PlannerVariant::Default {
                default_rows.insert(criterion.name(), s);
            }
        }
        if variant == PlannerVariant::Default {
            for operator in RemovalOperator::ALL {
                let s = probe(Criterion::Pcr, 0, &Masking { operator, substitutes: &substitutes })?;
                removal_rows.push(RemovalRow { name: operator.name(), csi_ins: s.csi_ins, csi_gt: s.csi_gt, cri: s.cri, ccs: s.ccs });
            }
            default_set = Some((set, substitutes));
        }
        matrix.push(MatrixPlanner { name: variant.name(), modules: rows });
    }
    let (default_set, substitutes) = default_set.ok_or(BenchError::Plan(PlanError::Backend("default planner missing".into())))?;
    let masking = Masking { operator: config.removal(), substitutes: &substitutes };

    // Controlled comparison with the noise sweep.
    let method_list = COMPARED_CRITERIA;
    let mut clean_scores = Vec::new();
    for &c in &method_list {
        let f = flags(c, &default_set.frames, &params, N_ENVIRONMENTS, random_k_seed(seed));
        clean_scores.push(flag_counts(&default_set, &f).score());
    }
    let mut noise_f1: Vec<BTreeMap<String, f64>> = vec![BTreeMap::new(); method_list.len()];
    let mut tcm_noise = Vec::new();
    for &noise in &NOISE_LEVELS {
        let noisy_config = SpurGenConfig::new(config.scenes(), seed, noise)?;
        let noisy = generate(&noisy_config);
        let plus_scenes: Vec<SpurScene> = noisy.iter().map(|s| with_inserted_object(s, &noisy_config)).collect();
        let set = audit_set(&default_planner, noisy, &physics, &params, mode, seed)?;
        let plus = audit_set(&default_planner, plus_scenes, &physics, &params, mode, seed)?;
        agents_audited += set.agents_ablated + plus.agents_ablated;
        for (k, &c) in method_list.iter().enumerate() {
            let f = flags(c, &set.frames, &params, N_ENVIRONMENTS, random_k_seed(seed));
            noise_f1[k].insert(format!("{noise:.1}"), flag_counts(&set, &f).score().f1);
        }
        let mut row = TcmNoiseRow { noise, csi_ins_base: 0.0, csi_ins_tcm: 0.0 };
        for (criterion, slot) in [(Criterion::None, &mut row.csi_ins_base), (Criterion::Pcr, &mut row.csi_ins_tcm)] {
            let f = flags(criterion, &set.frames, &params, N_ENVIRONMENTS, 0);
            let f_plus = flags(criterion, &plus.frames, &params, N_ENVIRONMENTS, 0);
            let original = Flagged { set: &set, flags: &f };
            *slot =
                probe_module(&default_planner, original, Flagged { set: &plus, flags: &f_plus }, None, &params, &masking)?.scores().csi_ins;
        }
        tcm_noise.push(row);
    }
    let controlled = Controlled {
        methods: method_list
            .iter()
            .zip(clean_scores)
            .zip(noise_f1)
            .map(|((c, s), nf)| MethodRow {
                name: c.name(),
                clean: Prf { precision: s.precision, recall: s.recall, f1: s.f1 },
                noise_f1: nf,
            })
            .collect(),
    };

    let probe = ProbeTable {
        planner: PlannerVariant::Default.name(),
        modules: [Criterion::None, Criterion::PhysicsOnly, Criterion::Pcr]
            .iter()
            .map(|c| {
                let s = default_rows.get(c.name()).copied().unwrap_or_default();
                ProbeRow { name: c.name(), csi_rho: s.csi_rho, csi_gt: s.csi_gt, csi_ins: s.csi_ins, masked_pct: s.masked_pct }
            })
            .collect(),
    };

    let composition = composition(&default_set);
    let sensitivity = sensitivity(&default_set, &params)?;
    let ablation = ablation(&params, seed);
    let (largest_correction, largest_view) = largest_correction(&default_planner, &default_set, &masking, seed)?;
    let base = default_rows.get("none").copied().unwrap_or_default();
    let pcr = default_rows.get("pcr").copied().unwrap_or_default();
    let tcm = TcmReport {
        csi_ins_base: base.csi_ins,
        csi_ins_tcm: pcr.csi_ins,
        inserted_flag_rate: pcr.inserted_flag_rate,
        inserted_spurious_flag_rate: pcr.inserted_spurious_flag_rate,
        largest_correction,
        noise: tcm_noise,
    };
    let figures = FigureData {
        params,
        physics,
        plane: plane_points(&default_set),
        example: example_view(&default_planner, &default_set, &masking, seed)?,
        largest: largest_view,
    };
    Ok(SeedOutput {
        seed,
        report: SeedReport {
            composition,
            controlled,
            probe,
            matrix: Matrix { planners: matrix },
            ablation,
            sensitivity,
            tcm,
            removal: RemovalTable { planner: PlannerVariant::Default.name(), operators: removal_rows },
            stability: StabilityTable { rows: stability_rows },
        },
        figures,
        agents_audited,
    })
}

/// PCR's flags on the clean set of one planner under each sigma mode.
fn stability_modes(set: &AuditedSet, params: &AuditParams, variant: PlannerVariant) -> Vec<StabilityRow> {
    StabilityMode::ALL
        .iter()
        .filter_map(|&mode| {
            let mut scored = set.clone();
            scored.restabilize(mode, params).then(|| {
                let f: Vec<Vec<bool>> = scored.frames.iter().map(FrameAudit::flags).collect();
                let s = flag_counts(&scored, &f).score();
                let flagged: usize = f.iter().flatten().filter(|&&x| x).count();
                StabilityRow {
                    planner: variant.name(),
                    mode: mode.name(),
                    precision: s.precision,
                    recall: s.recall,
                    f1: s.f1,
                    mean_sigma_spurious: mean_sigma(&scored, true),
                    mean_sigma_other: mean_sigma(&scored, false),
                    masked_pct: 100.0 * flagged as f64 / scored.agent_count().max(1) as f64,
                }
            })
        })
        .collect()
}

/// Mean sigma over the spurious agents (or over the others).
fn mean_sigma(set: &AuditedSet, spurious: bool) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (scene, frame) in set.scenes.iter().zip(&set.frames) {
        for (t, a) in scene.truth.iter().zip(&frame.agents) {
            if (t.role == Role::Spurious) == spurious {
                sum += a.sigma;
                n += 1;
            }
        }
    }
    sum / n.max(1) as f64
}

fn composition(set: &AuditedSet) -> Composition {
    let mut environments = BTreeMap::new();
    for e in Environment::ALL {
        environments.insert(e.name(), set.scenes.iter().filter(|s| s.environment == e).count());
    }
    let categories = Category::ALL
        .iter()
        .map(|&c| {
            let (mut count, mut rho, mut infl) = (0usize, 0.0, 0.0);
            for (scene, frame) in set.scenes.iter().zip(&set.frames) {
                for (t, a) in scene.truth.iter().zip(&frame.agents) {
                    if t.category == c {
                        count += 1;
                        rho += a.physics.rho;
                        infl += a.influence;
                    }
                }
            }
            let n = count.max(1) as f64;
            let role = match c {
                Category::Vehicle | Category::Pedestrian => "causal",
                Category::Tree => "benign",
                Category::Mailbox => "spurious",
                Category::Billboard => "spurious-sunny",
            };
            CategoryRow { name: c.name(), role, count, mean_rho: rho / n, mean_influence: infl / n }
        })
        .collect();
    Composition {
        scenes: set.scenes.len(),
        agents: set.agent_count(),
        spurious: set.scenes.iter().flat_map(|s| &s.truth).filter(|t| t.role == Role::Spurious).count(),
        environments,
        categories,
    }
}

/// PCR F1 as theta, rho_hi and lambda move (re-threshold without re-ablation).
fn sensitivity(set: &AuditedSet, params: &AuditParams) -> Result<Sensitivity, ParamError> {
    let point = |p: AuditParams, value: f64| {
        let mut rescored = set.clone();
        rescored.rescore(&p);
        let f: Vec<Vec<bool>> = rescored.frames.iter().map(FrameAudit::flags).collect();
        let s = flag_counts(set, &f).score();
        SweepPoint { value, f1: s.f1, precision: s.precision, recall: s.recall }
    };
    Ok(Sensitivity {
        theta: THETA_SWEEP.iter().map(|&v| Ok(point(params.with_theta(v)?, v))).collect::<Result<_, ParamError>>()?,
        rho_hi: RHO_HI_SWEEP.iter().map(|&v| Ok(point(params.with_rho_hi(v)?, v))).collect::<Result<_, ParamError>>()?,
        lambda: LAMBDA_SWEEP.iter().map(|&v| Ok(point(params.with_lambda(v)?, v))).collect::<Result<_, ParamError>>()?,
    })
}

/// Labelled agent populations with controlled signal profiles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Population {
    Causal,
    GlobalSpurious,
    LocalSpurious,
    Benign,
}

/// `ABLATION_POPULATION` agents per population: (population, I, rho, sigma).
pub fn ablation_populations(seed: u64) -> Vec<(Population, f64, f64, f64)> {
    let mut rng = stream_rng(seed, 0xAB1A, 0);
    let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.random::<f64>();
    let mut out = Vec::with_capacity(4 * ABLATION_POPULATION);
    for _ in 0..ABLATION_POPULATION {
        out.push((Population::Causal, u(0.55, 1.0), u(0.62, 0.95), u(0.0, 0.1)));
        out.push((Population::GlobalSpurious, u(0.45, 1.0), u(0.0, 0.1), u(0.0, 0.1)));
        out.push((Population::LocalSpurious, u(0.5, 1.0), u(0.3, 0.55), u(0.4, 1.0)));
        out.push((Population::Benign, u(0.0, 0.45), u(0.0, 0.5), u(0.0, 0.4)));
    }
    out
}

/// A flag rule on (influence, rho, sigma).
type Rule<'a> = Box<dyn Fn(f64, f64, f64) -> bool + 'a>;

/// Table ablation: influence only, + physics prior, + stability (full PCR).
pub fn ablation(params: &AuditParams, seed: u64) -> Ablation {
    let agents = ablation_populations(seed);
    let no_stability = AuditParams::new(params.theta(), params.rho_lo(), params.rho_hi(), 0.0).unwrap_or(*params);
    let configs: [(&'static str, Rule<'_>); 3] = [
        ("influence-only", Box::new(|i, _, _| i > params.theta())),
        ("influence+physics", Box::new(move |i, r, s| pcr_score(&no_stability, i, r, s).0 > params.theta())),
        ("pcr", Box::new(|i, r, s| pcr_score(params, i, r, s).0 > params.theta())),
    ];
    let configs = configs
        .iter()
        .map(|(name, rule)| {
            let mut all = FlagCounts::default();
            let (mut global, mut local) = (FlagCounts::default(), FlagCounts::default());
            for &(pop, i, r, s) in &agents {
                let flagged = rule(i, r, s);
                let spurious = matches!(pop, Population::GlobalSpurious | Population::LocalSpurious);
                all.add(flagged, spurious);
                match pop {
                    Population::GlobalSpurious => global.add(flagged, true),
                    Population::LocalSpurious => local.add(flagged, true),
                    _ => {}
                }
            }
            let s = all.score();
            AblationRow {
                name,
                precision: s.precision,
                recall: s.recall,
                f1: s.f1,
                recall_global: global.score().recall,
                recall_local: local.score().recall,
            }
        })
        .collect();
    Ablation { agents_per_population: ABLATION_POPULATION, configs }
}

/// Would the plan's ego box come within a 0.5 m safety margin of an
/// in-corridor agent (constant-velocity forecast of the true state) at any
/// step?
pub fn plan_reaches_agent(plan: &[[f64; 2]], scene: &SpurScene) -> bool {
    const CLEARANCE_M: f64 = 0.5;
    let (ego_half_x, ego_half_y) = (0.5 * EGO_BOX.length_m, 0.5 * EGO_BOX.width_m);
    plan.iter().enumerate().any(|(k, p)| {
        let t = (k + 1) as f64 * PLAN_DT_S;
        scene.truth.iter().any(|truth| {
            let s = &truth.state;
            let (hx, hy) = s.half_extents_m();
            let (x, y) = (s.x_m + s.vx_mps * t, s.y_m + s.vy_mps * t);
            let in_corridor = y.abs() - hy < LANE_HALF_WIDTH_M;
            in_corridor && (x - p[0]).abs() <= hx + ego_half_x + CLEARANCE_M && (y - p[1]).abs() <= hy + ego_half_y + CLEARANCE_M
        })
    })
}

fn view(planner: &MockPlanner, set: &AuditedSet, masking: &Masking<'_>, seed: u64, i: usize) -> Result<SceneView, PlanError> {
    let frame = set.frames[i].clone();
    let tcm_plan = masked_plan(planner, &set.scenes[i], &frame.flags(), masking)?;
    Ok(SceneView { seed, scene: set.scenes[i].clone(), frame, tcm_plan })
}

/// The scene whose PCR flags, masked, gain the most progress without
/// reaching an in-corridor agent (paper Fig. 7), by
/// [`crate::method::correction::largest_correction`].
fn largest_correction(
    planner: &MockPlanner,
    set: &AuditedSet,
    masking: &Masking<'_>,
    seed: u64,
) -> Result<(Option<Correction>, Option<SceneView>), PlanError> {
    let mut plans = BTreeMap::new();
    let mut candidates = Vec::new();
    for (i, (scene, frame)) in set.scenes.iter().zip(&set.frames).enumerate() {
        let mask = frame.flags();
        // Only corrections of purely spurious caution: every masked agent is
        // spurious by construction (a PCR false positive would "correct" a
        // causal brake). Other scenes are not planned at all.
        let purely_spurious = mask.iter().zip(&scene.truth).all(|(&m, t)| !m || t.role == Role::Spurious);
        if !mask.iter().any(|&m| m) || !purely_spurious {
            continue;
        }
        let plan = masked_plan(planner, scene, &mask, masking)?;
        let clean = !plan_reaches_agent(&plan, scene);
        candidates.push(CorrectionCandidate {
            index: i,
            progress_gain_m: PlanCorrection::between(&frame.base_plan, &plan).progress_gain_m(),
            clean,
        });
        plans.insert(i, plan);
    }
    let Some((i, tcm_plan)) = largest_clean(candidates).and_then(|c| plans.remove(&c.index).map(|p| (c.index, p))) else {
        return Ok((None, None));
    };
    let frame = set.frames[i].clone();
    let correction = PlanCorrection::between(&frame.base_plan, &tcm_plan);
    let correction = Correction {
        base_m: correction.base_progress_m,
        tcm_m: correction.tcm_progress_m,
        seed,
        scene: i,
        flagged: frame.flags().iter().filter(|&&f| f).count(),
    };
    Ok((Some(correction), Some(SceneView { seed, scene: set.scenes[i].clone(), frame, tcm_plan })))
}

/// The first sunny scene that shows every role (a cut-in, a mailbox and a
/// billboard), else scene 0.
fn example_view(planner: &MockPlanner, set: &AuditedSet, masking: &Masking<'_>, seed: u64) -> Result<SceneView, PlanError> {
    let has = |s: &SpurScene, c: Category| s.truth.iter().any(|t| t.category == c);
    let i = set
        .scenes
        .iter()
        .position(|s| {
            s.environment == Environment::Sunny
                && has(s, Category::Mailbox)
                && has(s, Category::Billboard)
                && s.truth.iter().any(|t| t.placement == Placement::CutIn)
        })
        .unwrap_or(0);
    view(planner, set, masking, seed, i)
}

fn plane_points(set: &AuditedSet) -> Vec<PlanePoint> {
    set.scenes
        .iter()
        .zip(&set.frames)
        .flat_map(|(s, f)| {
            s.truth.iter().zip(&f.agents).map(|(t, a)| PlanePoint {
                category: t.category,
                role: t.role,
                influence: a.influence,
                rho: a.physics.rho,
                flagged: a.flagged,
                protected: a.protected,
            })
        })
        .collect()
}

// ---------------------------------------------------------------- over seeds

/// The bench report: every table as mean and sd over seeds, with the
/// settings it was computed with and the paper's numbers beside ours (no
/// timing: that is the caller's).
pub fn aggregate(config: &BenchConfig, outputs: &[SeedOutput]) -> Result<BenchReport, BenchError> {
    let p = config.params();
    let reports: Vec<&SeedReport> = outputs.iter().map(|o| &o.report).collect();
    let report = BenchReport {
        config: ReportConfig {
            seeds: config.seeds(),
            seed_base: config.seed_base(),
            scenes: config.scenes(),
            theta: p.theta(),
            rho_lo: p.rho_lo(),
            rho_hi: p.rho_hi(),
            lambda: p.lambda(),
            removal: config.removal().name(),
            stability: config.stability().name(),
            reach: config.reach().name(),
            min_influence_m: p.min_influence_m(),
            noise_levels: NOISE_LEVELS,
        },
        results: SeedReport::over_seeds(&reports),
        paper: None,
        timing: None,
    };
    report.with_paper().map_err(|e| BenchError::Paper(e.to_string()))
}

/// Every seed of `config`, one after another, aggregated (the browser's
/// bench; the CLI runs the seeds on several threads).
pub fn bench_report(config: &BenchConfig) -> Result<BenchReport, BenchError> {
    let outputs = config.seed_list().into_iter().map(|seed| run_seed(config, seed)).collect::<Result<Vec<_>, _>>()?;
    aggregate(config, &outputs)
}

/// The seed whose largest correction gained most (the figures draw it).
pub fn best_correction(outputs: &[SeedOutput]) -> Option<&SeedOutput> {
    Correction::best_by(outputs, |o| o.report.tcm.largest_correction.as_ref())
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use crate::bench::spurgen::{MAX_SCENES, render_in};
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn a_bench_size_is_checked_at_both_ends() {
        let new =
            |seeds, scenes| BenchConfig::new(seeds, 0, scenes, AuditParams::default(), RemovalOperator::Null).map_err(|e| e.to_string());
        assert_eq!(new(0, 3).unwrap_err(), "seeds must be at least 1, got 0");
        assert_eq!(new(1, 2).unwrap_err(), "scenes must be at least 3, got 2");
        assert!(new(MAX_SEEDS + 1, 3).unwrap_err().starts_with("seeds must be at most 10000, got 10001"));
        assert!(new(1, MAX_SCENES + 1).unwrap_err().starts_with("scenes must be at most 1000000, got 1000001"));
        assert!(new(MAX_SEEDS, MAX_SCENES).is_ok());
    }

    #[test]
    fn the_seeds_never_wrap_past_the_largest() {
        let new = |seeds, seed_base| BenchConfig::new(seeds, seed_base, 3, AuditParams::default(), RemovalOperator::Null);
        assert_eq!(new(1, u64::MAX).unwrap().seed_list(), [u64::MAX]);
        assert_eq!(new(2, u64::MAX - 1).unwrap().seed_list(), [u64::MAX - 1, u64::MAX]);
        let err = new(2, u64::MAX).unwrap_err();
        assert_eq!(err, ParamError::SeedRange { seed_base: u64::MAX, seeds: 2 });
        assert!(err.to_string().ends_with("use a seed_base of at most 18446744073709551614"), "{err}");
        assert_eq!(err.names(), ["seed_base", "seeds"]);
    }

    #[test]
    fn a_render_names_its_agents_by_their_original_index() {
        // Agent 1 (a tree) dropped, the others shift up; one tree appended.
        assert_eq!(render_identities(&[Some(0), None, Some(1), Some(2)], 4), [0, 2, 3, 4]);
        // A render in the scene's own environment is the scene.
        let scene = &generate(&SpurGenConfig::clean(1, 0))[0];
        let (same, index) = render_in(scene, scene.environment, 0);
        assert_eq!(render_identities(&index, same.truth.len()), (0..scene.truth.len() as u64).collect::<Vec<_>>());
        // A shifted render keeps each kept agent under its identity.
        for scene in generate(&SpurGenConfig::clean(30, 1)) {
            let (shifted, index) = with_environment_shift(&scene, 1);
            for (j, &id) in render_identities(&index, shifted.truth.len()).iter().enumerate() {
                if let Some(original) = scene.truth.get(id as usize) {
                    // The same agent: its category and true place (its
                    // confidence is the new environment's).
                    let (a, b) = (original, &shifted.truth[j]);
                    assert_eq!((a.category, a.state.x_m, a.state.y_m), (b.category, b.state.x_m, b.state.y_m));
                }
            }
        }
    }
}
