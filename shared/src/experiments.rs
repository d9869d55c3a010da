//! One function per synthetic table and figure of the paper (Sec. VI), each
//! per seed, and [`aggregate`] for the mean and standard deviation over
//! seeds.
//!
//! A seed's report is a typed, serialisable [`SeedReport`]; the bench report
//! is the key-by-key mean of the seed reports as JSON, where every number
//! `k` gains a sibling `k_sd` (sample standard deviation over seeds). The
//! keys are the fixed contract of DESIGN.md section 2.

use std::collections::BTreeMap;

use rand::Rng;
use serde::Serialize;
use serde_json::{Map, Value};
use thiserror::Error;

use crate::audit::{AuditParams, FrameAudit, ParamError, Stability, audit_frame, score};
use crate::criteria::{Criterion, flags};
use crate::metrics::FlagCounts;
use crate::physics::PhysicsParams;
use crate::planner::{PlanError, Planner};
use crate::probe::{AuditedSet, ProbeScores, masked_plan, probe_module};
use crate::spurgen::{
    Category, Environment, LANE_HALF_WIDTH_M, MockPlanner, PlannerVariant, Role, SpurGenConfig, SpurScene, generate, stream_rng,
    with_inserted_object,
};
use crate::tcm::{Masking, RemovalOperator, Substitutes};

/// Noise levels of the sweep (sigma).
pub const NOISE_LEVELS: [f64; 3] = [0.5, 1.0, 1.5];
pub const THETA_SWEEP: [f64; 5] = [0.3, 0.4, 0.5, 0.6, 0.7];
pub const RHO_HI_SWEEP: [f64; 5] = [0.4, 0.5, 0.6, 0.7, 0.8];
pub const LAMBDA_SWEEP: [f64; 5] = [0.0, 0.5, 1.0, 1.5, 2.0];
/// Agents per population of the signal-fusion ablation.
pub const ABLATION_POPULATION: usize = 500;
/// Size of the prototype dictionary of the backdoor-style TCM.
pub const PROTOTYPES: usize = 4;
/// Groups (classes) and environments of SpurGen, as sigma and the invariance test pool them.
pub const N_GROUPS: usize = Category::ALL.len();
pub const N_ENVIRONMENTS: usize = Environment::ALL.len();

#[derive(Debug, Error)]
pub enum BenchError {
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error("planner failed: {0}")]
    Plan(#[from] PlanError),
}

/// Validated bench settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BenchConfig {
    seeds: usize,
    seed_base: u64,
    scenes: usize,
    params: AuditParams,
    removal: RemovalOperator,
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
        Ok(Self { seeds, seed_base, scenes, params, removal })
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
        (0..self.seeds as u64).map(|k| self.seed_base.wrapping_add(k)).collect()
    }
}

/// Audits a scene set with one planner and scores it (sigma over the set).
pub fn audit_set(
    planner: &MockPlanner,
    scenes: Vec<SpurScene>,
    physics: &PhysicsParams,
    params: &AuditParams,
) -> Result<AuditedSet, PlanError> {
    let mut frames = scenes.iter().map(|s| audit_frame(planner, s, physics)).collect::<Result<Vec<_>, _>>()?;
    let stability = Stability::estimate(&frames, N_GROUPS, N_ENVIRONMENTS);
    score(&mut frames, params, &stability);
    Ok(AuditedSet { scenes, frames })
}

/// Number of audited agents in a set.
pub fn agent_count(set: &AuditedSet) -> usize {
    set.frames.iter().map(|f| f.agents.len()).sum()
}

fn substitutes_for(planner: &MockPlanner, scenes: &[SpurScene], seed: u64) -> Substitutes {
    let mut queries = Vec::new();
    for s in scenes {
        planner.queries(s, &mut queries);
    }
    Substitutes::fit(&queries, planner.query_dim(), PROTOTYPES, seed)
}

fn flag_counts(set: &AuditedSet, flags: &[Vec<bool>]) -> FlagCounts {
    let mut c = FlagCounts::default();
    for (scene, f) in set.scenes.iter().zip(flags) {
        for (&flagged, t) in f.iter().zip(&scene.truth) {
            c.add(flagged, t.role == Role::Spurious);
        }
    }
    c
}

/// The random-k control's seed for a bench seed.
pub fn random_k_seed(seed: u64) -> u64 {
    seed ^ 0xA11C_E5ED
}

// ---------------------------------------------------------------- reports

#[derive(Debug, Clone, Serialize)]
pub struct SeedReport {
    pub composition: Composition,
    pub controlled: Controlled,
    pub probe: ProbeTable,
    pub matrix: Matrix,
    pub ablation: Ablation,
    pub sensitivity: Sensitivity,
    pub tcm: TcmReport,
    pub removal: RemovalTable,
}

#[derive(Debug, Clone, Serialize)]
pub struct Composition {
    pub scenes: usize,
    pub agents: usize,
    pub spurious: usize,
    pub environments: BTreeMap<&'static str, usize>,
    pub categories: Vec<CategoryRow>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CategoryRow {
    pub name: &'static str,
    pub role: &'static str,
    pub count: usize,
    pub mean_rho: f64,
    pub mean_influence: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Controlled {
    pub methods: Vec<MethodRow>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Prf {
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct MethodRow {
    pub name: &'static str,
    pub clean: Prf,
    pub noise_f1: BTreeMap<String, f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ProbeTable {
    pub planner: &'static str,
    pub modules: Vec<ProbeRow>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ProbeRow {
    pub name: &'static str,
    pub csi_rho: f64,
    pub csi_gt: f64,
    pub csi_ins: f64,
    pub masked_pct: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Matrix {
    pub planners: Vec<MatrixPlanner>,
}

#[derive(Debug, Clone, Serialize)]
pub struct MatrixPlanner {
    pub name: &'static str,
    pub modules: Vec<MatrixRow>,
}

#[derive(Debug, Clone, Serialize)]
pub struct MatrixRow {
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

#[derive(Debug, Clone, Serialize)]
pub struct Ablation {
    pub agents_per_population: usize,
    pub configs: Vec<AblationRow>,
}

#[derive(Debug, Clone, Serialize)]
pub struct AblationRow {
    pub name: &'static str,
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
    pub recall_global: f64,
    pub recall_local: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Sensitivity {
    pub theta: Vec<SweepPoint>,
    pub rho_hi: Vec<SweepPoint>,
    pub lambda: Vec<SweepPoint>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SweepPoint {
    pub value: f64,
    pub f1: f64,
    pub precision: f64,
    pub recall: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TcmReport {
    pub csi_ins_base: f64,
    pub csi_ins_tcm: f64,
    pub inserted_flag_rate: f64,
    pub largest_correction: Correction,
    pub noise: Vec<TcmNoiseRow>,
}

#[derive(Debug, Clone, Serialize)]
pub struct TcmNoiseRow {
    pub noise: f64,
    pub csi_ins_base: f64,
    pub csi_ins_tcm: f64,
}

/// The scene with the largest plan correction under TCM, among scenes whose
/// flags are all spurious by construction and whose TCM plan reaches no
/// in-corridor agent.
#[derive(Debug, Clone, Serialize)]
pub struct Correction {
    /// Progress of the base plan over the horizon (final x), metres.
    pub base_m: f64,
    /// Progress of the TCM plan, metres.
    pub tcm_m: f64,
    pub seed: u64,
    pub scene: usize,
    pub flagged: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct RemovalTable {
    pub planner: &'static str,
    pub operators: Vec<RemovalRow>,
}

#[derive(Debug, Clone, Serialize)]
pub struct RemovalRow {
    pub name: &'static str,
    pub csi_ins: f64,
    pub csi_gt: f64,
    pub cri: f64,
    pub ccs: f64,
}

/// What the figures draw beyond the tables (not part of the JSON).
#[derive(Debug, Clone)]
pub struct FigureData {
    pub params: AuditParams,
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
    let physics = PhysicsParams::default();
    let params = *config.params();
    let clean = generate(&SpurGenConfig { scenes: config.scenes(), seed, noise: 0.0 });
    let default_planner = MockPlanner::new(PlannerVariant::Default);

    let mut matrix = Vec::new();
    let mut default_rows: BTreeMap<&'static str, ProbeScores> = BTreeMap::new();
    let mut default_set = None;
    let mut removal_rows = Vec::new();
    let mut agents_audited = 0;
    for variant in PlannerVariant::ALL {
        let planner = MockPlanner::new(variant);
        let set = audit_set(&planner, clean.clone(), &physics, &params)?;
        let plus_scenes: Vec<SpurScene> = clean.iter().map(|s| with_inserted_object(s, seed, 0.0)).collect();
        let plus = audit_set(&planner, plus_scenes, &physics, &params)?;
        agents_audited += agent_count(&set) + agent_count(&plus);
        let substitutes = substitutes_for(&planner, &set.scenes, seed);
        let masking = Masking { operator: config.removal(), substitutes: &substitutes };
        let mut rows = Vec::new();
        for criterion in Criterion::ALL {
            let f = flags(criterion, &set.frames, &params, N_ENVIRONMENTS, random_k_seed(seed));
            let f_plus = flags(criterion, &plus.frames, &params, N_ENVIRONMENTS, random_k_seed(seed) ^ 1);
            let s = probe_module(&planner, &set, &plus, &f, &f_plus, &params, &masking, seed)?.scores();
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
            let f = flags(Criterion::Pcr, &set.frames, &params, N_ENVIRONMENTS, 0);
            let f_plus = flags(Criterion::Pcr, &plus.frames, &params, N_ENVIRONMENTS, 0);
            for operator in RemovalOperator::ALL {
                let m = Masking { operator, substitutes: &substitutes };
                let s = probe_module(&planner, &set, &plus, &f, &f_plus, &params, &m, seed)?.scores();
                removal_rows.push(RemovalRow { name: operator.name(), csi_ins: s.csi_ins, csi_gt: s.csi_gt, cri: s.cri, ccs: s.ccs });
            }
            default_set = Some((set, substitutes));
        }
        matrix.push(MatrixPlanner { name: variant.name(), modules: rows });
    }
    let (default_set, substitutes) = default_set.ok_or(BenchError::Plan(PlanError::Backend("default planner missing".into())))?;
    let masking = Masking { operator: config.removal(), substitutes: &substitutes };

    // Controlled comparison with the noise sweep.
    let method_list = [
        Criterion::InfluenceOnly,
        Criterion::PhysicsOnly,
        Criterion::InvarianceOnly,
        Criterion::RandomK,
        Criterion::ConfidenceK,
        Criterion::Pcr,
    ];
    let mut clean_scores = Vec::new();
    for &c in &method_list {
        let f = flags(c, &default_set.frames, &params, N_ENVIRONMENTS, random_k_seed(seed));
        clean_scores.push(flag_counts(&default_set, &f).score());
    }
    let mut noise_f1: Vec<BTreeMap<String, f64>> = vec![BTreeMap::new(); method_list.len()];
    let mut tcm_noise = Vec::new();
    for &noise in &NOISE_LEVELS {
        let noisy = generate(&SpurGenConfig { scenes: config.scenes(), seed, noise });
        let plus_scenes: Vec<SpurScene> = noisy.iter().map(|s| with_inserted_object(s, seed, noise)).collect();
        let set = audit_set(&default_planner, noisy, &physics, &params)?;
        let plus = audit_set(&default_planner, plus_scenes, &physics, &params)?;
        agents_audited += agent_count(&set) + agent_count(&plus);
        for (k, &c) in method_list.iter().enumerate() {
            let f = flags(c, &set.frames, &params, N_ENVIRONMENTS, random_k_seed(seed));
            noise_f1[k].insert(format!("{noise:.1}"), flag_counts(&set, &f).score().f1);
        }
        let mut row = TcmNoiseRow { noise, csi_ins_base: 0.0, csi_ins_tcm: 0.0 };
        for (criterion, slot) in [(Criterion::None, &mut row.csi_ins_base), (Criterion::Pcr, &mut row.csi_ins_tcm)] {
            let f = flags(criterion, &set.frames, &params, N_ENVIRONMENTS, 0);
            let f_plus = flags(criterion, &plus.frames, &params, N_ENVIRONMENTS, 0);
            *slot = probe_module(&default_planner, &set, &plus, &f, &f_plus, &params, &masking, seed)?.scores().csi_ins;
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
        largest_correction,
        noise: tcm_noise,
    };
    let figures = FigureData {
        params,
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
        },
        figures,
        agents_audited,
    })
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
        agents: agent_count(set),
        spurious: set.scenes.iter().flat_map(|s| &s.truth).filter(|t| t.role == Role::Spurious).count(),
        environments,
        categories,
    }
}

/// PCR F1 as theta, rho_hi and lambda move (re-threshold without re-ablation).
fn sensitivity(set: &AuditedSet, params: &AuditParams) -> Result<Sensitivity, ParamError> {
    let stability = Stability::estimate(&set.frames, N_GROUPS, N_ENVIRONMENTS);
    let point = |p: AuditParams, value: f64| {
        let mut frames = set.frames.clone();
        score(&mut frames, &p, &stability);
        let f: Vec<Vec<bool>> = frames.iter().map(FrameAudit::flags).collect();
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
        ("influence+physics", Box::new(move |i, r, s| crate::audit::pcr_score(&no_stability, i, r, s).0 > params.theta())),
        ("pcr", Box::new(|i, r, s| crate::audit::pcr_score(params, i, r, s).0 > params.theta())),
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
    let physics = PhysicsParams::default();
    let (ego_half_x, ego_half_y) = (0.5 * physics.config().ego_length_m, 0.5 * physics.config().ego_width_m);
    plan.iter().enumerate().any(|(k, p)| {
        let t = (k + 1) as f64 * crate::spurgen::PLAN_DT_S;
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

fn largest_correction(
    planner: &MockPlanner,
    set: &AuditedSet,
    masking: &Masking<'_>,
    seed: u64,
) -> Result<(Correction, Option<SceneView>), PlanError> {
    let mut best: Option<(f64, usize, Vec<[f64; 2]>)> = None;
    for (i, (scene, frame)) in set.scenes.iter().zip(&set.frames).enumerate() {
        let mask = frame.flags();
        // Only corrections of purely spurious caution: every masked agent is
        // spurious by construction (a PCR false positive would "correct" a
        // causal brake).
        let purely_spurious = mask.iter().zip(&scene.truth).all(|(&m, t)| !m || t.role == Role::Spurious);
        if !mask.iter().any(|&m| m) || !purely_spurious {
            continue;
        }
        let plan = masked_plan(planner, scene, &mask, masking)?;
        if plan_reaches_agent(&plan, scene) {
            continue;
        }
        let gain = plan.last().map_or(0.0, |p| p[0]) - frame.base_plan.last().map_or(0.0, |p| p[0]);
        if best.as_ref().is_none_or(|(g, _, _)| gain > *g) {
            best = Some((gain, i, plan));
        }
    }
    let Some((_, i, tcm_plan)) = best else {
        return Ok((Correction { base_m: 0.0, tcm_m: 0.0, seed, scene: 0, flagged: 0 }, None));
    };
    let frame = set.frames[i].clone();
    let correction = Correction {
        base_m: frame.base_plan.last().map_or(0.0, |p| p[0]),
        tcm_m: tcm_plan.last().map_or(0.0, |p| p[0]),
        seed,
        scene: i,
        flagged: frame.flags().iter().filter(|&&f| f).count(),
    };
    Ok((correction, Some(SceneView { seed, scene: set.scenes[i].clone(), frame, tcm_plan })))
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
                && s.truth.iter().any(|t| t.placement == crate::spurgen::Placement::CutIn)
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

/// The bench report: per-key means over seeds with `_sd` siblings, plus the
/// settings, and the largest correction over all seeds (not averaged).
pub fn aggregate(config: &BenchConfig, outputs: &[SeedOutput]) -> Value {
    let values: Vec<Value> = outputs.iter().map(|o| serde_json::to_value(&o.report).unwrap_or(Value::Null)).collect();
    let mut report = mean_of(&values);
    if let Some(best) = outputs
        .iter()
        .max_by(|a, b| {
            let gain = |o: &SeedOutput| o.report.tcm.largest_correction.tcm_m - o.report.tcm.largest_correction.base_m;
            gain(a).total_cmp(&gain(b))
        })
        .and_then(|o| serde_json::to_value(&o.report.tcm.largest_correction).ok())
        && let Some(tcm) = report.get_mut("tcm").and_then(Value::as_object_mut)
    {
        tcm.insert("largest_correction".into(), best);
        tcm.remove("largest_correction_sd");
    }
    let mut root = Map::new();
    root.insert(
        "config".into(),
        serde_json::json!({
            "seeds": config.seeds(),
            "seed_base": config.seed_base(),
            "scenes": config.scenes(),
            "theta": config.params().theta(),
            "rho_lo": config.params().rho_lo(),
            "rho_hi": config.params().rho_hi(),
            "lambda": config.params().lambda(),
            "removal": config.removal().name(),
            "noise_levels": NOISE_LEVELS,
        }),
    );
    if let Value::Object(map) = report {
        root.extend(map);
    }
    Value::Object(root)
}

/// Key-by-key mean of structurally identical JSON values; numbers gain a
/// `<key>_sd` sibling with the sample standard deviation.
fn mean_of(values: &[Value]) -> Value {
    let Some(first) = values.first() else { return Value::Null };
    match first {
        Value::Object(map) => {
            let mut out = Map::new();
            for (key, v) in map {
                let column: Vec<Value> = values.iter().map(|x| x.get(key).cloned().unwrap_or(Value::Null)).collect();
                if v.is_number() {
                    let nums: Vec<f64> = column.iter().filter_map(Value::as_f64).collect();
                    let s = crate::stats::MeanSd::of(&nums);
                    out.insert(key.clone(), serde_json::json!(s.mean));
                    out.insert(format!("{key}_sd"), serde_json::json!(s.sd));
                } else {
                    out.insert(key.clone(), mean_of(&column));
                }
            }
            Value::Object(out)
        }
        Value::Array(items) => Value::Array(
            (0..items.len())
                .map(|i| mean_of(&values.iter().map(|x| x.get(i).cloned().unwrap_or(Value::Null)).collect::<Vec<_>>()))
                .collect(),
        ),
        Value::Number(_) => {
            let nums: Vec<f64> = values.iter().filter_map(Value::as_f64).collect();
            serde_json::json!(crate::stats::mean(&nums))
        }
        other => other.clone(),
    }
}
