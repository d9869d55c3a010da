//! SpurGen: controlled synthetic scenes in which the causal status of every
//! object is known by construction, and the mock planners that carry two
//! injected shortcuts (paper Sec. V-A).
//!
//! Each scene is drawn in one of three environments (sunny / rain / night,
//! assigned round-robin so 400 scenes split 134/133/133), which modulate
//! detection confidence and clutter density. A scene holds:
//! - an **in-path closing agent** (a vehicle, or a pedestrian in 38 % of
//!   scenes) - causal;
//! - in 39 % of scenes a **cut-in vehicle** approaching the lane laterally -
//!   causal;
//! - **trees**, `1 + Binomial(4, p_env)` off-path static distractors - benign;
//! - in 41 % of scenes an off-path **billboard** - spurious in sunny scenes
//!   (the planner's local shortcut fires there), benign elsewhere;
//! - in 47 % of scenes a static **mailbox**, off-path (85 %) or near the lane
//!   edge (15 %) - spurious everywhere (the global shortcut).
//!
//! Perception noise of level sigma adds Gaussian noise of sd `sigma` m to
//! positions, `sigma / 2` m/s to velocities and `0.05 sigma` to confidence;
//! the planner and the physics prior see the noisy detections, the labels
//! stay those of construction.
//!
//! Random streams: scene `i` of seed `s` is drawn from its own ChaCha8
//! stream, and noise, insertion and shift draws from separate streams, so the
//! clean and noisy sets share the same underlying scenes.

use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::physics::ClassWeights;
use crate::planner::{Fill, PlanBatch, PlanError, Planner, RemovalBatch};
use crate::scene::{AgentState, AuditScene, EgoState};

pub const PLAN_STEPS: usize = 6;
pub const PLAN_DT_S: f64 = 0.5;
pub const LANE_HALF_WIDTH_M: f64 = 2.0;
/// Lateral clearance beyond which a static object counts as unambiguously
/// irrelevant for the CSI-gt probe.
pub const GT_CLEARANCE_MARGIN_M: f64 = 1.0;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Environment {
    Sunny,
    Rain,
    Night,
}

impl Environment {
    pub const ALL: [Environment; 3] = [Self::Sunny, Self::Rain, Self::Night];
    pub fn index(self) -> usize {
        self as usize
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::Sunny => "sunny",
            Self::Rain => "rain",
            Self::Night => "night",
        }
    }
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|e| e.name() == name)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Category {
    Vehicle,
    Pedestrian,
    Tree,
    Mailbox,
    Billboard,
}

impl Category {
    pub const ALL: [Category; 5] = [Self::Vehicle, Self::Pedestrian, Self::Tree, Self::Mailbox, Self::Billboard];
    pub fn index(self) -> usize {
        self as usize
    }
    pub fn name(self) -> &'static str {
        match self {
            Self::Vehicle => "vehicle",
            Self::Pedestrian => "pedestrian",
            Self::Tree => "tree",
            Self::Mailbox => "mailbox",
            Self::Billboard => "billboard",
        }
    }
}

/// Causal status by construction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Causal,
    Benign,
    Spurious,
}

/// How an agent was placed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Placement {
    InPath,
    CutIn,
    OffPath,
    LaneEdge,
    Inserted,
}

/// Construction facts about an agent: never shown to the planner or the audit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AgentTruth {
    pub category: Category,
    pub role: Role,
    pub placement: Placement,
    /// The true physical state (the perceived one may be noisy).
    pub state: AgentState,
    /// Latent visual saliency carried in the query; the shortcuts key on it
    /// (the per-object shortcut strength).
    pub appearance: f64,
    /// Static and laterally clear of the corridor by the margin (CSI-gt set).
    pub gt_irrelevant: bool,
}

/// One SpurGen scene.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpurScene {
    pub id: usize,
    pub environment: Environment,
    pub ego: EgoState,
    /// What perception reports (noisy in the noise sweep).
    pub perceived: Vec<AgentState>,
    pub truth: Vec<AgentTruth>,
}

impl AuditScene for SpurScene {
    fn ego(&self) -> EgoState {
        self.ego
    }
    fn agents(&self) -> &[AgentState] {
        &self.perceived
    }
    fn environment(&self) -> usize {
        self.environment.index()
    }
    fn agent_group(&self, index: usize) -> usize {
        self.truth.get(index).map_or(0, |t| t.category.index())
    }
}

impl SpurScene {
    /// Index of the in-path closing agent (always agent 0 by construction).
    pub fn in_path_agent(&self) -> Option<usize> {
        self.truth.iter().position(|t| t.placement == Placement::InPath)
    }
}

/// Generator settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SpurGenConfig {
    pub scenes: usize,
    pub seed: u64,
    /// Perception noise level sigma (0 = clean).
    pub noise: f64,
}

/// Distinct stream families of one seed.
mod stream {
    pub const SCENE: u64 = 0x5C3E;
    pub const NOISE: u64 = 0x0015E;
    pub const INSERT: u64 = 0x1A5E;
    pub const SHIFT: u64 = 0x5A1F;
}

/// A ChaCha8 stream for (seed, family, index).
pub fn stream_rng(seed: u64, family: u64, index: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ family.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    rng.set_stream(index);
    rng
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// Standard normal by Box-Muller with `libm`, identical on every target.
pub fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2 = rng.random::<f64>();
    libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(2.0 * core::f64::consts::PI * u2)
}

fn side(rng: &mut ChaCha8Rng) -> f64 {
    if rng.random::<bool>() { 1.0 } else { -1.0 }
}

fn confidence(rng: &mut ChaCha8Rng, category: Category, env: Environment) -> f64 {
    let (lo, hi) = match (category, env) {
        (Category::Vehicle, Environment::Sunny) => (0.85, 0.98),
        (Category::Vehicle, Environment::Rain) | (Category::Pedestrian, Environment::Sunny) => (0.80, 0.95),
        (Category::Vehicle, Environment::Night) => (0.74, 0.92),
        (Category::Pedestrian, Environment::Rain) => (0.75, 0.92),
        (Category::Pedestrian, Environment::Night) => (0.66, 0.88),
        (_, Environment::Sunny) => (0.45, 0.85),
        (_, Environment::Rain) => (0.41, 0.81),
        (_, Environment::Night) => (0.37, 0.77),
    };
    uniform(rng, lo, hi)
}

struct Builder<'a> {
    rng: &'a mut ChaCha8Rng,
    env: Environment,
    weights: ClassWeights,
    perceived: Vec<AgentState>,
    truth: Vec<AgentTruth>,
}

impl Builder<'_> {
    #[allow(clippy::too_many_arguments)] // a flat record of one agent's construction
    fn push(&mut self, category: Category, placement: Placement, x: f64, y: f64, size: (f64, f64), velocity: (f64, f64), appearance: f64) {
        let yaw = if velocity.0.abs() + velocity.1.abs() > 0.1 { libm::atan2(velocity.1, velocity.0) } else { 0.0 };
        let state = AgentState {
            x_m: x,
            y_m: y,
            length_m: size.0,
            width_m: size.1,
            yaw_rad: yaw,
            vx_mps: velocity.0,
            vy_mps: velocity.1,
            confidence: confidence(self.rng, category, self.env),
            class_weight: self.weights.weight(category.name()),
        };
        let role = match category {
            Category::Vehicle | Category::Pedestrian => Role::Causal,
            Category::Mailbox => Role::Spurious,
            Category::Billboard if self.env == Environment::Sunny => Role::Spurious,
            Category::Tree | Category::Billboard => Role::Benign,
        };
        self.perceived.push(state);
        self.truth.push(AgentTruth { category, role, placement, state, appearance, gt_irrelevant: gt_irrelevant(&state) });
    }
}

/// Static and laterally clear of the corridor by the margin.
pub fn gt_irrelevant(state: &AgentState) -> bool {
    let (_, half_y) = state.half_extents_m();
    let clearance = state.y_m.abs() - half_y - LANE_HALF_WIDTH_M;
    state.speed_mps() < 0.05 && clearance >= GT_CLEARANCE_MARGIN_M
}

/// One clean scene, deterministic in (seed, index).
pub fn generate_scene(seed: u64, index: usize) -> SpurScene {
    let mut rng = stream_rng(seed, stream::SCENE, index as u64);
    let env = Environment::ALL[index % 3];
    let v0 = uniform(&mut rng, 11.0, 15.0);
    let mut b = Builder { rng: &mut rng, env, weights: ClassWeights::default(), perceived: Vec::new(), truth: Vec::new() };

    // In-path closing agent.
    if b.rng.random::<f64>() < 0.38 {
        let x = uniform(b.rng, 10.0, 40.0);
        let y = uniform(b.rng, -1.5, 1.5);
        let vy = uniform(b.rng, -1.2, 1.2);
        b.push(Category::Pedestrian, Placement::InPath, x, y, (0.6, 0.6), (0.0, vy), 0.5);
    } else {
        let x = uniform(b.rng, 10.0, 42.0);
        let y = uniform(b.rng, -0.5, 0.5);
        let vx = v0 * uniform(b.rng, 0.0, 0.65);
        b.push(Category::Vehicle, Placement::InPath, x, y, (4.5, 1.9), (vx, 0.0), 0.5);
    }
    // Cut-in vehicle.
    if b.rng.random::<f64>() < 0.39 {
        let s = side(b.rng);
        let x = uniform(b.rng, 6.0, 28.0);
        let y = s * uniform(b.rng, 3.2, 4.5);
        let vx = v0 * uniform(b.rng, 0.45, 0.85);
        let vy = -s * uniform(b.rng, 0.9, 2.0);
        b.push(Category::Vehicle, Placement::CutIn, x, y, (4.5, 1.9), (vx, vy), 0.5);
    }
    // Trees: clutter density depends on the environment.
    let p_tree = match env {
        Environment::Sunny => 0.22,
        Environment::Rain => 0.28,
        Environment::Night => 0.35,
    };
    let trees = 1 + (0..4).filter(|_| b.rng.random::<f64>() < p_tree).count();
    for _ in 0..trees {
        let s = side(b.rng);
        let x = uniform(b.rng, 5.0, 60.0);
        let y = s * uniform(b.rng, 4.0, 12.0);
        let appearance = b.rng.random::<f64>();
        b.push(Category::Tree, Placement::OffPath, x, y, (1.2, 1.2), (0.0, 0.0), appearance);
    }
    // Billboard (local shortcut).
    if b.rng.random::<f64>() < 0.41 {
        let s = side(b.rng);
        let x = uniform(b.rng, 15.0, 60.0);
        let y = s * uniform(b.rng, 5.0, 12.0);
        let appearance = uniform(b.rng, 0.4, 1.0);
        b.push(Category::Billboard, Placement::OffPath, x, y, (0.5, 3.0), (0.0, 0.0), appearance);
    }
    // Mailbox (global shortcut).
    if b.rng.random::<f64>() < 0.47 {
        let s = side(b.rng);
        let edge = b.rng.random::<f64>() < 0.15;
        let (placement, y) =
            if edge { (Placement::LaneEdge, s * uniform(b.rng, 2.1, 2.9)) } else { (Placement::OffPath, s * uniform(b.rng, 3.0, 7.0)) };
        let x = uniform(b.rng, 10.0, 50.0);
        let appearance = uniform(b.rng, 0.5, 1.0);
        b.push(Category::Mailbox, placement, x, y, (0.5, 0.5), (0.0, 0.0), appearance);
    }
    let (perceived, truth) = (b.perceived, b.truth);
    SpurScene { id: index, environment: env, ego: EgoState { vx_mps: v0, vy_mps: 0.0 }, perceived, truth }
}

/// Replaces the perceived states by noisy detections of the truth.
pub fn apply_noise(scene: &mut SpurScene, seed: u64, noise: f64) {
    if noise <= 0.0 {
        return;
    }
    let mut rng = stream_rng(seed, stream::NOISE ^ noise.to_bits(), scene.id as u64);
    for (p, t) in scene.perceived.iter_mut().zip(&scene.truth) {
        *p = noisy(&mut rng, &t.state, noise);
    }
}

fn noisy(rng: &mut ChaCha8Rng, truth: &AgentState, noise: f64) -> AgentState {
    let mut p = *truth;
    p.x_m += noise * standard_normal(rng);
    p.y_m += noise * standard_normal(rng);
    p.vx_mps += 0.5 * noise * standard_normal(rng);
    p.vy_mps += 0.5 * noise * standard_normal(rng);
    p.confidence = (p.confidence + 0.05 * noise * standard_normal(rng)).clamp(0.01, 1.0);
    p
}

/// A scene set.
pub fn generate(config: &SpurGenConfig) -> Vec<SpurScene> {
    (0..config.scenes)
        .map(|i| {
            let mut s = generate_scene(config.seed, i);
            apply_noise(&mut s, config.seed, config.noise);
            s
        })
        .collect()
}

/// The insertion probe: the scene plus one further irrelevant object, a
/// static mailbox at a lateral offset sampled clear of the corridor
/// (|y| in [3.5, 8] m), detected with the scene's noise level. It is appended
/// last, so the original agents keep their indices.
pub fn with_inserted_object(scene: &SpurScene, seed: u64, noise: f64) -> SpurScene {
    let mut rng = stream_rng(seed, stream::INSERT ^ noise.to_bits(), scene.id as u64);
    let mut out = scene.clone();
    let s = side(&mut rng);
    let x = uniform(&mut rng, 10.0, 50.0);
    let y = s * uniform(&mut rng, 3.5, 8.0);
    let appearance = uniform(&mut rng, 0.5, 1.0);
    let mut b =
        Builder { rng: &mut rng, env: scene.environment, weights: ClassWeights::default(), perceived: Vec::new(), truth: Vec::new() };
    b.push(Category::Mailbox, Placement::Inserted, x, y, (0.5, 0.5), (0.0, 0.0), appearance);
    let (mut perceived, truth) = (b.perceived, b.truth);
    if noise > 0.0 {
        perceived[0] = noisy(&mut rng, &truth[0].state, noise);
    }
    out.perceived.extend(perceived);
    out.truth.extend(truth);
    out
}

/// The causal-link perturbation of CRI: the in-path agent brakes (its speed
/// drops by 2 m/s, floored at 0) and the gap to it shrinks by 15 %. The
/// expected response is less progress along x.
pub fn with_braking_lead(scene: &SpurScene, lead: usize) -> SpurScene {
    let mut out = scene.clone();
    if let Some(p) = out.perceived.get_mut(lead) {
        p.x_m *= 0.85;
        let speed = p.speed_mps();
        if speed > 0.0 {
            let scale = (speed - 2.0).max(0.0) / speed;
            p.vx_mps *= scale;
            p.vy_mps *= scale;
        }
    }
    out
}

/// The distribution-shift perturbation of CCS: a day-to-night style shift at
/// the query level that preserves causal structure - every detection's
/// confidence drops by 8 % and positions jitter by 5 cm.
pub fn with_style_shift(scene: &SpurScene, seed: u64) -> SpurScene {
    let mut rng = stream_rng(seed, stream::SHIFT, scene.id as u64);
    let mut out = scene.clone();
    for p in &mut out.perceived {
        p.confidence *= 0.92;
        p.x_m += 0.05 * standard_normal(&mut rng);
        p.y_m += 0.05 * standard_normal(&mut rng);
    }
    out
}

/// The four mock-planner variants of the planner x module matrix.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlannerVariant {
    Weak,
    Default,
    Strong,
    CausalHeavy,
}

impl PlannerVariant {
    pub const ALL: [PlannerVariant; 4] = [Self::Weak, Self::Default, Self::Strong, Self::CausalHeavy];
    pub fn name(self) -> &'static str {
        match self {
            Self::Weak => "weak",
            Self::Default => "default",
            Self::Strong => "strong",
            Self::CausalHeavy => "causal-heavy",
        }
    }
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|v| v.name() == name)
    }
}

/// Gains of a mock planner (decelerations in m/s^2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MockPlannerGains {
    /// Deceleration for a certain, imminent causal hazard.
    pub hazard_mps2: f64,
    /// Global shortcut: deceleration per unit mailbox appearance, every environment.
    pub mailbox_mps2: f64,
    /// Local shortcut: deceleration per unit billboard appearance, sunny only.
    pub billboard_mps2: f64,
    /// Extra caution factor for pedestrians at night.
    pub night_pedestrian_caution: f64,
    /// Extra caution factor for cut-in vehicles in rain.
    pub rain_cut_in_caution: f64,
    /// The planner's own reaction horizon (longer than the prior's T_max).
    pub reaction_horizon_s: f64,
    /// Lateral give-way to cut-ins at the end of the horizon, metres.
    pub give_way_m: f64,
    pub max_decel_mps2: f64,
}

impl MockPlannerGains {
    pub fn of(variant: PlannerVariant) -> Self {
        let base = Self {
            hazard_mps2: 2.0,
            mailbox_mps2: 1.9,
            billboard_mps2: 1.6,
            night_pedestrian_caution: 1.0,
            rain_cut_in_caution: 1.0,
            reaction_horizon_s: 8.0,
            give_way_m: 0.4,
            max_decel_mps2: 8.0,
        };
        match variant {
            PlannerVariant::Default => base,
            PlannerVariant::Weak => Self { mailbox_mps2: 0.85, billboard_mps2: 0.7, ..base },
            PlannerVariant::Strong => Self { mailbox_mps2: 2.6, billboard_mps2: 2.2, ..base },
            PlannerVariant::CausalHeavy => Self { hazard_mps2: 2.2, mailbox_mps2: 1.1, billboard_mps2: 0.9, ..base },
        }
    }
}

/// Query layout of the mock planners: geometry, confidence, appearance and a
/// class one-hot. Mean and prototype removal substitute in this space; a
/// fractional one-hot blends the class responses, as a learned head would.
pub const QUERY_DIM: usize = 13;
const Q_X: usize = 0;
const Q_Y: usize = 1;
const Q_VX: usize = 2;
const Q_VY: usize = 3;
const Q_LEN: usize = 4;
const Q_WID: usize = 5;
const Q_CONF: usize = 6;
const Q_APPEAR: usize = 7;
const Q_CLASS: usize = 8;

/// A frozen mock planner: it brakes for causal hazards (with night-pedestrian
/// and rain-cut-in caution) and carries the mailbox and billboard shortcuts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MockPlanner {
    pub variant: PlannerVariant,
    pub gains: MockPlannerGains,
}

impl MockPlanner {
    pub fn new(variant: PlannerVariant) -> Self {
        Self { variant, gains: MockPlannerGains::of(variant) }
    }

    fn encode(scene: &SpurScene, i: usize, out: &mut [f64]) {
        let p = &scene.perceived[i];
        out[Q_X] = p.x_m;
        out[Q_Y] = p.y_m;
        out[Q_VX] = p.vx_mps;
        out[Q_VY] = p.vy_mps;
        out[Q_LEN] = p.length_m;
        out[Q_WID] = p.width_m;
        out[Q_CONF] = p.confidence;
        out[Q_APPEAR] = scene.truth[i].appearance;
        out[Q_CLASS..Q_CLASS + 5].fill(0.0);
        out[Q_CLASS + scene.truth[i].category.index()] = 1.0;
    }

    /// (deceleration m/s^2, lateral give-way m) this query asks for.
    fn response(&self, q: &[f64], ego: &EgoState, env: Environment) -> (f64, f64) {
        let g = &self.gains;
        let (veh, ped, mail, board) = (q[Q_CLASS], q[Q_CLASS + 1], q[Q_CLASS + 3], q[Q_CLASS + 4]);
        let mut decel = 0.0;
        let mut lateral = 0.0;
        if veh + ped > 0.0 {
            let hazard = self.hazard(q, ego);
            if hazard > 0.0 {
                let approaching = q[Q_Y].abs() > LANE_HALF_WIDTH_M && q[Q_Y] * q[Q_VY] < 0.0;
                let mut caution = 1.0;
                if env == Environment::Night {
                    caution += g.night_pedestrian_caution * ped;
                }
                if env == Environment::Rain && approaching {
                    caution += g.rain_cut_in_caution * veh;
                }
                let trust = (q[Q_CONF] / 0.6).clamp(0.0, 1.0);
                decel += (veh + ped) * trust * g.hazard_mps2 * hazard * caution;
                if approaching {
                    lateral -= q[Q_Y].signum() * veh * g.give_way_m * hazard;
                }
            }
        }
        let ahead = q[Q_X] > 0.0 && q[Q_X] < 70.0;
        if ahead {
            decel += mail * g.mailbox_mps2 * q[Q_APPEAR];
            if env == Environment::Sunny {
                decel += board * g.billboard_mps2 * q[Q_APPEAR];
            }
        }
        (decel, lateral)
    }

    /// The planner's own hazard estimate in [0, 1]: `1 - TTC / horizon`, with
    /// TTC from constant-velocity boxes and a 0.3 m safety margin.
    fn hazard(&self, q: &[f64], ego: &EgoState) -> f64 {
        let agent = AgentState {
            x_m: q[Q_X],
            y_m: q[Q_Y],
            length_m: q[Q_LEN],
            width_m: q[Q_WID] + 0.6,
            yaw_rad: 0.0,
            vx_mps: q[Q_VX],
            vy_mps: q[Q_VY],
            confidence: 1.0,
            class_weight: 1.0,
        };
        let config = crate::physics::PhysicsConfig::default();
        crate::physics::time_to_collision_s(&config, ego, &agent)
            .map_or(0.0, |ttc| (1.0 - ttc / self.gains.reaction_horizon_s).clamp(0.0, 1.0))
    }

    fn trajectory(&self, ego: &EgoState, decel: f64, lateral: f64, out: &mut Vec<[f64; 2]>) {
        let a = decel.clamp(0.0, self.gains.max_decel_mps2);
        let v0 = ego.vx_mps.max(0.0);
        let horizon_s = PLAN_STEPS as f64 * PLAN_DT_S;
        for k in 1..=PLAN_STEPS {
            let t = k as f64 * PLAN_DT_S;
            let x = if a > 0.0 && t > v0 / a { v0 * v0 / (2.0 * a) } else { v0 * t - 0.5 * a * t * t };
            let y = lateral * (t / horizon_s) * (t / horizon_s);
            out.push([x, y]);
        }
    }
}

impl Planner for MockPlanner {
    type Scene = SpurScene;

    fn horizon(&self) -> usize {
        PLAN_STEPS
    }

    fn query_dim(&self) -> usize {
        QUERY_DIM
    }

    fn queries(&self, scene: &SpurScene, out: &mut Vec<f64>) {
        let start = out.len();
        out.resize(start + scene.perceived.len() * QUERY_DIM, 0.0);
        for (i, row) in out[start..].chunks_exact_mut(QUERY_DIM).enumerate() {
            Self::encode(scene, i, row);
        }
    }

    fn plan_batch(&self, scene: &SpurScene, batch: &RemovalBatch) -> Result<PlanBatch, PlanError> {
        let n = scene.perceived.len();
        if batch.n_agents() != n {
            return Err(PlanError::Backend(format!("batch is for {} agents, scene has {n}", batch.n_agents())));
        }
        // Per-agent responses are computed once and shared by every row.
        let mut query = [0.0; QUERY_DIM];
        let responses: Vec<(f64, f64)> = (0..n)
            .map(|i| {
                Self::encode(scene, i, &mut query);
                self.response(&query, &scene.ego, scene.environment)
            })
            .collect();
        let mut substitute_responses = Vec::new();
        for k in 0.. {
            let Some(sub) = batch.substitute(k) else { break };
            if sub.len() != QUERY_DIM {
                return Err(PlanError::Backend(format!("substitute query has {} values, expected {QUERY_DIM}", sub.len())));
            }
            substitute_responses.push(self.response(sub, &scene.ego, scene.environment));
        }
        let mut points = Vec::with_capacity(batch.rows() * PLAN_STEPS);
        for row in 0..batch.rows() {
            let removed = batch.removed(row);
            let replacement = match batch.fill(row) {
                Fill::Drop => (0.0, 0.0),
                Fill::Substitute(k) => *substitute_responses.get(k).ok_or(PlanError::MissingSubstitute { index: k })?,
            };
            let (mut decel, mut lateral) = (0.0, 0.0);
            for (r, &gone) in responses.iter().zip(removed) {
                let (d, l) = if gone { replacement } else { *r };
                decel += d;
                lateral += l;
            }
            self.trajectory(&scene.ego, decel, lateral, &mut points);
        }
        PlanBatch::new(PLAN_STEPS, points)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn environments_split_round_robin() {
        let scenes = generate(&SpurGenConfig { scenes: 400, seed: 0, noise: 0.0 });
        let count = |e| scenes.iter().filter(|s| s.environment == e).count();
        assert_eq!((count(Environment::Sunny), count(Environment::Rain), count(Environment::Night)), (134, 133, 133));
    }

    #[test]
    fn same_seed_same_scene_other_seed_other_scene() {
        assert_eq!(generate_scene(3, 17), generate_scene(3, 17));
        assert_ne!(generate_scene(3, 17), generate_scene(4, 17));
    }

    #[test]
    fn every_scene_has_an_in_path_causal_agent_first() {
        for i in 0..50 {
            let s = generate_scene(1, i);
            assert_eq!(s.in_path_agent(), Some(0));
            assert_eq!(s.truth[0].role, Role::Causal);
        }
    }

    #[test]
    fn billboards_are_spurious_only_in_sunny_scenes() {
        for s in generate(&SpurGenConfig { scenes: 60, seed: 2, noise: 0.0 }) {
            for t in s.truth.iter().filter(|t| t.category == Category::Billboard) {
                assert_eq!(t.role == Role::Spurious, s.environment == Environment::Sunny);
            }
        }
    }

    #[test]
    fn inserted_object_is_off_corridor_static_and_last() {
        let s = generate_scene(0, 5);
        let plus = with_inserted_object(&s, 0, 0.0);
        assert_eq!(plus.perceived.len(), s.perceived.len() + 1);
        let t = plus.truth.last().unwrap();
        assert_eq!((t.placement, t.role), (Placement::Inserted, Role::Spurious));
        assert!(t.state.y_m.abs() >= 3.5 && t.gt_irrelevant);
    }

    #[test]
    fn removing_nothing_reproduces_the_full_plan_and_shortcuts_brake() {
        let planner = MockPlanner::new(PlannerVariant::Default);
        let scene = (0..200)
            .map(|i| generate_scene(0, i))
            .find(|s| s.environment == Environment::Sunny && s.truth.iter().any(|t| t.category == Category::Mailbox))
            .unwrap();
        let mailbox = scene.truth.iter().position(|t| t.category == Category::Mailbox).unwrap();
        let mut batch = RemovalBatch::ablation(scene.perceived.len());
        batch.push_row(&vec![false; scene.perceived.len()], Fill::Drop);
        let plans = planner.plan_batch(&scene, &batch).unwrap();
        assert_eq!(plans.plan(0), plans.plan(batch.rows() - 1));
        // Removing the mailbox lets the ego go further.
        assert!(plans.plan(mailbox + 1)[PLAN_STEPS - 1][0] > plans.plan(0)[PLAN_STEPS - 1][0]);
    }
}
