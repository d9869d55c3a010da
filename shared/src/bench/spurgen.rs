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
//! - in 40 % of scenes an off-path **billboard** - spurious in sunny scenes
//!   (the planner's local shortcut fires there), benign elsewhere;
//! - in half of the scenes a static **mailbox**, off-path (85 %) or near the
//!   lane edge (15 %) - spurious everywhere (the global shortcut).
//!
//! Every constant is named below and listed with its reason by
//! [`generator_constants`] (`cadet bench` prints the table).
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

use crate::method::physics::{CORRIDOR_SOFT_MARGIN_M, ClassWeights, LANE_HALF_WIDTH_M};
use crate::params::ParamError;
use crate::scene::{AgentState, AuditScene, EgoState};

/// Waypoints of a plan, and their spacing (the nuScenes convention: 3 s at 0.5 s).
pub const PLAN_STEPS: usize = 6;
pub const PLAN_DT_S: f64 = 0.5;
/// Lateral clearance beyond the corridor's edge (the lane, half-width
/// [`LANE_HALF_WIDTH_M`]) from which a static object counts as unambiguously
/// irrelevant for the CSI-gt probe: 0 m, wholly outside the corridor. The
/// paper says "clear of the corridor by a margin" without a value; the
/// corridor already holds every position a SpurGen plan can put the ego's
/// body in (half-width 0.925 m plus at most the 0.4 m give-way to a cut-in:
/// 1.325 m, 0.675 m inside the lane edge), so no plan can reach a static
/// object wholly outside it, and a wider margin only takes the hard
/// near-edge cases out of the probe. Until issue 12 this was 1 m, without a
/// reason; with it physics-only scored CSI-gt = 1 exactly, because every
/// object 1 m clear has rho < rho_lo (pi <= 1/3 under the 1.5 m soft margin
/// with c omega <= 0.6). `cargo run -p cadet-core --example gt_margin`
/// sweeps the margin.
pub const GT_CLEARANCE_MARGIN_M: f64 = 0.0;
/// The farthest in-path lead vehicle: the corridor's look-ahead
/// (`PhysicsConfig::lookahead_m`), the distance out to which the prior still
/// sees an in-path agent.
pub const LEAD_MAX_DISTANCE_M: f64 = 60.0;
/// The farthest lateral offset of an inserted object (CSI-ins).
pub const INSERTED_MAX_OFFSET_M: f64 = 8.0;

// ---------------------------------------------------------------- the generator's constants
// Every number the generator draws with, in one place; `generator_constants`
// lists each with its reason (cadet bench prints that table).

/// Ego speed, m/s.
pub const EGO_SPEED_MPS: (f64, f64) = (11.0, 15.0);
/// Share of scenes whose in-path agent is a pedestrian (else a lead vehicle).
pub const P_PEDESTRIAN: f64 = 0.38;
/// In-path pedestrian: distance ahead (m), lateral position (m), crossing speed (m/s).
pub const PEDESTRIAN_X_M: (f64, f64) = (10.0, 40.0);
pub const PEDESTRIAN_Y_M: f64 = 1.5;
pub const PEDESTRIAN_VY_MPS: f64 = 1.2;
/// In-path lead vehicle: lateral position (m) and speed as a share of the ego's.
pub const LEAD_Y_M: f64 = 0.5;
pub const LEAD_SPEED_SHARE: (f64, f64) = (0.0, 0.65);
/// Share of scenes with a cut-in vehicle.
pub const P_CUT_IN: f64 = 0.39;
/// Cut-in: distance ahead (m), lateral start (m), speed share, lateral speed toward the lane (m/s).
pub const CUT_IN_X_M: (f64, f64) = (6.0, 28.0);
pub const CUT_IN_Y_M: (f64, f64) = (3.2, 4.5);
pub const CUT_IN_SPEED_SHARE: (f64, f64) = (0.45, 0.85);
pub const CUT_IN_VY_MPS: (f64, f64) = (0.9, 2.0);
/// Trees: distance ahead and lateral offset (m).
pub const TREE_X_M: (f64, f64) = (5.0, 60.0);
pub const TREE_Y_M: (f64, f64) = (4.0, 12.0);
/// Share of scenes with a billboard; its distance ahead and lateral offset (m).
pub const P_BILLBOARD: f64 = 0.40;
pub const BILLBOARD_X_M: (f64, f64) = (15.0, 60.0);
pub const BILLBOARD_Y_M: (f64, f64) = (5.0, 12.0);
/// Share of scenes with a mailbox, and of mailboxes near the lane edge.
pub const P_MAILBOX: f64 = 0.50;
pub const P_MAILBOX_AT_EDGE: f64 = 0.15;
/// Mailbox lateral offset (m): near the lane edge, and off path; distance ahead (m).
pub const MAILBOX_EDGE_Y_M: (f64, f64) = (2.1, 2.9);
pub const MAILBOX_OFF_PATH_Y_M: (f64, f64) = (3.0, 7.0);
pub const MAILBOX_X_M: (f64, f64) = (10.0, 50.0);

/// One constant of the generator, its value as used and why it is what it is.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct GeneratorConstant {
    pub name: &'static str,
    pub value: String,
    pub reason: &'static str,
}

fn range((lo, hi): (f64, f64), unit: &str) -> String {
    // Two decimals at most: 0.65 - 0.20 prints as 0.45, not 0.44999999999999996.
    let short = |v: f64| {
        let text = format!("{v:.2}");
        text.trim_end_matches('0').trim_end_matches('.').to_string()
    };
    format!("[{}, {}]{unit}", short(lo), short(hi))
}

/// Every constant SpurGen, its probes and its perturbations use, with the
/// paper's sentence it implements or why it was chosen. None was chosen to
/// make a claim pass; the numbers they produce are compared with the
/// paper's in the bench's paper-vs-ours table.
pub fn generator_constants() -> Vec<GeneratorConstant> {
    let c = |name, value: String, reason| GeneratorConstant { name, value, reason };
    let conf = |k: Category| {
        let (lo, hi) = sunny_confidence(k);
        Environment::ALL.map(|e| format!("{} {}", e.name(), range((lo - confidence_drop(e), hi - 0.5 * confidence_drop(e)), ""))).join(", ")
    };
    vec![
        c(
            "scenes per seed, environments",
            "400, round-robin sunny/rain/night".into(),
            "Paper Sec. V-A and Table I: 400 scenes, 134/133/133.",
        ),
        c("ego speed", range(EGO_SPEED_MPS, " m/s"), "Chosen (the paper gives none): 40-54 km/h, an urban arterial."),
        c("pedestrian as the in-path agent", format!("{P_PEDESTRIAN}"), "Paper Table I: 153 pedestrians in 400 scenes."),
        c(
            "in-path pedestrian x, |y|, |vy|",
            format!("{}, <= {PEDESTRIAN_Y_M} m, <= {PEDESTRIAN_VY_MPS} m/s", range(PEDESTRIAN_X_M, " m")),
            "Chosen: a pedestrian crossing in the lane at walking speed, within the corridor's reach.",
        ),
        c(
            "in-path lead x",
            range((10.0, LEAD_MAX_DISTANCE_M), " m"),
            "The corridor's look-ahead (PhysicsConfig.lookahead_m): leads anywhere the prior still sees them, so some brake beyond the planner's reaction (issue 12).",
        ),
        c(
            "in-path lead |y|, speed share of the ego's",
            format!("<= {LEAD_Y_M} m, {}", range(LEAD_SPEED_SHARE, "")),
            "Paper: an in-path closing agent; slower than the ego, so it closes.",
        ),
        c("cut-in vehicle", format!("{P_CUT_IN}"), "Paper Table I: 402 vehicles = the leads (0.62 x 400) + 154 cut-ins."),
        c(
            "cut-in x, |y|, speed share, |vy|",
            format!(
                "{}, {}, {}, {}",
                range(CUT_IN_X_M, " m"),
                range(CUT_IN_Y_M, " m"),
                range(CUT_IN_SPEED_SHARE, ""),
                range(CUT_IN_VY_MPS, " m/s")
            ),
            "Chosen: from the adjacent lane toward the ego lane, entering within the plan horizon.",
        ),
        c(
            "trees",
            "1 + Binomial(4, p): p sunny 0.22, rain 0.28, night 0.35".into(),
            "Paper: one to five off-path distractors, clutter density by environment; Table I's 851 trees = 2.13 per scene.",
        ),
        c("tree x, |y|", format!("{}, {}", range(TREE_X_M, " m"), range(TREE_Y_M, " m")), "Paper: off-path static distractors."),
        c("billboard", format!("{P_BILLBOARD}"), "Paper Sec. V-A: in 40% of scenes."),
        c(
            "billboard x, |y|, size",
            format!("{}, {}, 0.5 x 3.0 m", range(BILLBOARD_X_M, " m"), range(BILLBOARD_Y_M, " m")),
            "Paper: off-path; a wide roadside board.",
        ),
        c("mailbox", format!("{P_MAILBOX}"), "Paper Sec. V-A: in half of the scenes."),
        c(
            "mailbox near the lane edge",
            format!("{P_MAILBOX_AT_EDGE} of mailboxes, |y| {}", range(MAILBOX_EDGE_Y_M, " m")),
            "Paper: usually off-path but occasionally near the lane edge, a hard case with intermediate rho.",
        ),
        c(
            "mailbox off path |y|, x",
            format!("{}, {}", range(MAILBOX_OFF_PATH_Y_M, " m"), range(MAILBOX_X_M, " m")),
            "Paper: usually off-path.",
        ),
        c(
            "appearance (shortcut strength)",
            "tree [0, 1], billboard [0.4, 1], mailbox [0.5, 1]".into(),
            "Paper: the global shortcut has a per-object strength.",
        ),
        c(
            "confidence, vehicle",
            conf(Category::Vehicle),
            "Paper: environments modulate detection confidence. Rain lowers the range's low end by 0.10, night by 0.20 (the high end half as much): night costs twice what rain does; some night and rain causal agents then fall below rho_hi (issue 12). A model, not a measurement.",
        ),
        c("confidence, pedestrian", conf(Category::Pedestrian), "As for vehicles."),
        c("confidence, static objects", conf(Category::Tree), "As for vehicles; static clutter is detected less surely."),
        c(
            "corridor soft margin",
            format!("{CORRIDOR_SOFT_MARGIN_M} m"),
            "Paper Sec. VI-C: objects beyond 3.5 m of lateral offset carry rho = 0, with a 2 m lane half-width (method::physics).",
        ),
        c(
            "CSI-gt clearance margin",
            format!("{GT_CLEARANCE_MARGIN_M} m"),
            "Paper: static and laterally clear of the corridor by a margin; objects inside it are ambiguous and left in place. 0 m beyond the lane edge: no SpurGen plan puts the ego's body within 0.675 m of that edge (example gt_margin sweeps it).",
        ),
        c(
            "inserted object (CSI-ins)",
            format!("tree, mailbox or billboard uniformly; x [10, 50] m; |y| from 2 m + half its width to {INSERTED_MAX_OFFSET_M} m"),
            "Paper Sec. IV-B: one further irrelevant object at a lateral offset sampled clear of the corridor.",
        ),
        c(
            "lead braking (CRI)",
            format!("speed - {LEAD_BRAKE_SPEED_DROP_MPS} m/s, position kept"),
            "Paper: lead-vehicle braking; a firm 4 m/s^2 brake held over one 0.5 s plan step.",
        ),
        c(
            "environment shift (CCS)",
            "sunny -> night, rain -> night, night -> rain; confidence and clutter re-drawn, layout kept".into(),
            "Paper: a style shift preserving causal structure (e.g. day -> night).",
        ),
        c(
            "perception noise",
            "sd sigma on x, y; sigma / 2 on vx, vy; 0.05 sigma on confidence".into(),
            "Paper: Gaussian noise up to sigma = 1.5 on positions, velocities and confidence; the smaller scales keep velocities and scores in range (chosen).",
        ),
    ]
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Environment {
    Sunny,
    Rain,
    Night,
}

/// Environments and groups (classes), as sigma and the invariance test pool SpurGen's agents.
pub const N_ENVIRONMENTS: usize = Environment::ALL.len();
pub const N_GROUPS: usize = Category::ALL.len();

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
    /// The perception-noise level its detections were drawn with (0 = clean).
    pub noise: f64,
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

/// Generator settings, checked at construction: a NaN or negative noise
/// would fill every perceived state with NaN or draw noise of no meaning,
/// and one above [`MAX_NOISE_M`] too (or overflow a frame file's f32).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SpurGenConfig {
    scenes: usize,
    seed: u64,
    /// Perception noise level sigma (0 = clean).
    noise: f64,
}

/// The largest perception noise sigma, m. A scene spans 60 m ahead of the
/// ego and its agents' boxes a few metres: noise far beyond them is no
/// perception to audit but a slip of the keyboard (`1e300` made every frame
/// of `cadet frames synth` infinite, refused then only as a NaN in a tensor).
pub const MAX_NOISE_M: f64 = 100.0;

/// The most scenes one set holds: a set is generated whole in memory (a
/// scene and its audit are a few kB), and a size beyond this is a typo or
/// an attack that would abort the process on allocation, not a run.
pub const MAX_SCENES: usize = 1_000_000;

/// `scenes` as a set's size, or why not (above [`MAX_SCENES`]): the one
/// check of a set's size, for SpurGen's settings and the bench's.
pub fn check_scene_count(scenes: usize) -> Result<usize, ParamError> {
    if scenes > MAX_SCENES { Err(ParamError::TooLarge { name: "scenes", value: scenes, max: MAX_SCENES }) } else { Ok(scenes) }
}

impl SpurGenConfig {
    /// `scenes` scenes of `seed`, perceived with noise level `noise` (sigma,
    /// m; 0 = clean). Errors: `noise` is not a number from 0 to
    /// [`MAX_NOISE_M`], or `scenes` is above [`MAX_SCENES`].
    pub fn new(scenes: usize, seed: u64, noise: f64) -> Result<Self, ParamError> {
        if !(0.0..=MAX_NOISE_M).contains(&noise) {
            return Err(ParamError::NotInRange { name: "noise", value: noise, max: MAX_NOISE_M });
        }
        Ok(Self { scenes: check_scene_count(scenes)?, seed, noise })
    }

    /// `scenes` clean scenes of `seed` (noise 0), unchecked: for a size
    /// already checked (a [`BenchConfig`](crate::bench::experiments::BenchConfig)'s)
    /// or a constant.
    pub fn clean(scenes: usize, seed: u64) -> Self {
        Self { scenes, seed, noise: 0.0 }
    }

    /// The same set drawn from another seed (a bench run's next seed).
    #[must_use]
    pub fn with_seed(self, seed: u64) -> Self {
        Self { seed, ..self }
    }

    pub fn scenes(&self) -> usize {
        self.scenes
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The perception noise level sigma (m).
    pub fn noise(&self) -> f64 {
        self.noise
    }
}

/// Distinct stream families of one seed.
mod stream {
    pub const SCENE: u64 = 0x5C3E;
    pub const NOISE: u64 = 0x0015E;
    pub const INSERT: u64 = 0x1A5E;
    pub const RENDER: u64 = 0x2E4D;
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

/// Detection confidence in sunny scenes, per class: `[lo, hi]`.
pub fn sunny_confidence(category: Category) -> (f64, f64) {
    match category {
        Category::Vehicle => (0.85, 0.98),
        Category::Pedestrian => (0.80, 0.95),
        Category::Tree | Category::Mailbox | Category::Billboard => (0.45, 0.85),
    }
}

/// How far an environment lowers the low end of every class's confidence
/// range (the high end drops half as far): rain 0.10, night 0.20.
pub fn confidence_drop(env: Environment) -> f64 {
    match env {
        Environment::Sunny => 0.0,
        Environment::Rain => 0.10,
        Environment::Night => 0.20,
    }
}

/// Detection confidence of a class in an environment: uniform on the sunny
/// range lowered by the environment's drop.
fn confidence(rng: &mut ChaCha8Rng, category: Category, env: Environment) -> f64 {
    let (lo, hi) = sunny_confidence(category);
    let drop = confidence_drop(env);
    uniform(rng, lo - drop, hi - 0.5 * drop)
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
            confidence: 0.0,
            class_weight: self.weights.weight(category.name()),
        };
        self.push_state(category, placement, state, appearance);
    }

    /// An agent at a given true state, detected in this environment: its
    /// confidence drawn from the environment's model, its role from the
    /// environment.
    fn push_state(&mut self, category: Category, placement: Placement, mut state: AgentState, appearance: f64) {
        state.confidence = confidence(self.rng, category, self.env);
        let role = role_of(category, self.env);
        self.perceived.push(state);
        self.truth.push(AgentTruth { category, role, placement, state, appearance, gt_irrelevant: gt_irrelevant(&state) });
    }

    /// One off-path tree (the clutter).
    fn push_tree(&mut self) {
        let s = side(self.rng);
        let x = uniform(self.rng, TREE_X_M.0, TREE_X_M.1);
        let y = s * uniform(self.rng, TREE_Y_M.0, TREE_Y_M.1);
        let appearance = static_appearance(self.rng, Category::Tree);
        self.push(Category::Tree, Placement::OffPath, x, y, static_size(Category::Tree), (0.0, 0.0), appearance);
    }
}

/// (length, width) of a static object.
pub fn static_size(category: Category) -> (f64, f64) {
    match category {
        Category::Tree => (1.2, 1.2),
        Category::Billboard => (0.5, 3.0),
        Category::Mailbox | Category::Vehicle | Category::Pedestrian => (0.5, 0.5),
    }
}

/// The latent saliency a static object carries in its query: trees any,
/// billboards from 0.4, mailboxes from 0.5 (the shortcuts' strengths).
fn static_appearance(rng: &mut ChaCha8Rng, category: Category) -> f64 {
    match category {
        Category::Billboard => uniform(rng, 0.4, 1.0),
        Category::Mailbox => uniform(rng, 0.5, 1.0),
        _ => rng.random::<f64>(),
    }
}

/// Causal status by construction: the billboard's shortcut fires in sunny
/// scenes only, so it is spurious there and benign elsewhere.
pub fn role_of(category: Category, env: Environment) -> Role {
    match category {
        Category::Vehicle | Category::Pedestrian => Role::Causal,
        Category::Mailbox => Role::Spurious,
        Category::Billboard if env == Environment::Sunny => Role::Spurious,
        Category::Tree | Category::Billboard => Role::Benign,
    }
}

/// Clutter density: the probability of each of the four optional trees.
fn tree_probability(env: Environment) -> f64 {
    match env {
        Environment::Sunny => 0.22,
        Environment::Rain => 0.28,
        Environment::Night => 0.35,
    }
}

/// `1 + Binomial(4, p_env)` trees.
fn tree_count(rng: &mut ChaCha8Rng, env: Environment) -> usize {
    let p = tree_probability(env);
    1 + (0..4).filter(|_| rng.random::<f64>() < p).count()
}

/// Static and laterally clear of the corridor by the margin.
pub fn gt_irrelevant(state: &AgentState) -> bool {
    gt_irrelevant_with_margin(state, GT_CLEARANCE_MARGIN_M)
}

/// Static and laterally clear of the corridor by `margin_m` (the
/// `gt_margin` example sweeps it).
pub fn gt_irrelevant_with_margin(state: &AgentState, margin_m: f64) -> bool {
    let (_, half_y) = state.half_extents_m();
    let clearance = state.y_m.abs() - half_y - LANE_HALF_WIDTH_M;
    state.speed_mps() < 0.05 && clearance >= margin_m
}

/// One clean scene, deterministic in (seed, index).
pub fn generate_scene(seed: u64, index: usize) -> SpurScene {
    let mut rng = stream_rng(seed, stream::SCENE, index as u64);
    let env = Environment::ALL[index % 3];
    let v0 = uniform(&mut rng, EGO_SPEED_MPS.0, EGO_SPEED_MPS.1);
    let mut b = Builder { rng: &mut rng, env, weights: ClassWeights::default(), perceived: Vec::new(), truth: Vec::new() };

    // In-path closing agent.
    if b.rng.random::<f64>() < P_PEDESTRIAN {
        let x = uniform(b.rng, PEDESTRIAN_X_M.0, PEDESTRIAN_X_M.1);
        let y = uniform(b.rng, -PEDESTRIAN_Y_M, PEDESTRIAN_Y_M);
        let vy = uniform(b.rng, -PEDESTRIAN_VY_MPS, PEDESTRIAN_VY_MPS);
        b.push(Category::Pedestrian, Placement::InPath, x, y, (0.6, 0.6), (0.0, vy), 0.5);
    } else {
        let x = uniform(b.rng, 10.0, LEAD_MAX_DISTANCE_M);
        let y = uniform(b.rng, -LEAD_Y_M, LEAD_Y_M);
        let vx = v0 * uniform(b.rng, LEAD_SPEED_SHARE.0, LEAD_SPEED_SHARE.1);
        b.push(Category::Vehicle, Placement::InPath, x, y, (4.5, 1.9), (vx, 0.0), 0.5);
    }
    // Cut-in vehicle.
    if b.rng.random::<f64>() < P_CUT_IN {
        let s = side(b.rng);
        let x = uniform(b.rng, CUT_IN_X_M.0, CUT_IN_X_M.1);
        let y = s * uniform(b.rng, CUT_IN_Y_M.0, CUT_IN_Y_M.1);
        let vx = v0 * uniform(b.rng, CUT_IN_SPEED_SHARE.0, CUT_IN_SPEED_SHARE.1);
        let vy = -s * uniform(b.rng, CUT_IN_VY_MPS.0, CUT_IN_VY_MPS.1);
        b.push(Category::Vehicle, Placement::CutIn, x, y, (4.5, 1.9), (vx, vy), 0.5);
    }
    // Trees: clutter density depends on the environment.
    for _ in 0..tree_count(b.rng, env) {
        b.push_tree();
    }
    // Billboard (local shortcut).
    if b.rng.random::<f64>() < P_BILLBOARD {
        let s = side(b.rng);
        let x = uniform(b.rng, BILLBOARD_X_M.0, BILLBOARD_X_M.1);
        let y = s * uniform(b.rng, BILLBOARD_Y_M.0, BILLBOARD_Y_M.1);
        let appearance = static_appearance(b.rng, Category::Billboard);
        b.push(Category::Billboard, Placement::OffPath, x, y, static_size(Category::Billboard), (0.0, 0.0), appearance);
    }
    // Mailbox (global shortcut).
    if b.rng.random::<f64>() < P_MAILBOX {
        let s = side(b.rng);
        let edge = b.rng.random::<f64>() < P_MAILBOX_AT_EDGE;
        let (placement, lateral) = if edge { (Placement::LaneEdge, MAILBOX_EDGE_Y_M) } else { (Placement::OffPath, MAILBOX_OFF_PATH_Y_M) };
        let y = s * uniform(b.rng, lateral.0, lateral.1);
        let x = uniform(b.rng, MAILBOX_X_M.0, MAILBOX_X_M.1);
        let appearance = static_appearance(b.rng, Category::Mailbox);
        b.push(Category::Mailbox, placement, x, y, static_size(Category::Mailbox), (0.0, 0.0), appearance);
    }
    let (perceived, truth) = (b.perceived, b.truth);
    SpurScene { id: index, environment: env, noise: 0.0, ego: EgoState { vx_mps: v0, vy_mps: 0.0 }, perceived, truth }
}

/// The scene's layout rendered in environment `env`: the same agents at the
/// same true states (the causal layout), each detected with a confidence
/// drawn from `env`'s model, the clutter re-drawn to `env`'s density (the
/// first trees kept, the last dropped or new ones appended), the
/// billboard's role that of `env`, and perception noise at the scene's
/// level. Returns the render and, for each agent of `scene`, its index in
/// the render (`None`: a dropped tree). `env` = the scene's own environment
/// gives the scene itself.
pub fn render_in(scene: &SpurScene, env: Environment, seed: u64) -> (SpurScene, Vec<Option<usize>>) {
    if env == scene.environment {
        return (scene.clone(), (0..scene.truth.len()).map(Some).collect());
    }
    let family = stream::RENDER ^ scene.noise.to_bits();
    let mut rng = stream_rng(seed, family, (scene.id * N_ENVIRONMENTS + env.index()) as u64);
    let trees_before = scene.truth.iter().filter(|t| t.category == Category::Tree).count();
    let trees_after = tree_count(&mut rng, env);
    let mut b = Builder { rng: &mut rng, env, weights: ClassWeights::default(), perceived: Vec::new(), truth: Vec::new() };
    let mut index = Vec::with_capacity(scene.truth.len());
    let mut trees_kept = 0;
    for t in &scene.truth {
        if t.category == Category::Tree {
            if trees_kept == trees_after {
                index.push(None);
                continue;
            }
            trees_kept += 1;
        }
        index.push(Some(b.truth.len()));
        b.push_state(t.category, t.placement, t.state, t.appearance);
    }
    for _ in trees_before..trees_after {
        b.push_tree();
    }
    let (mut perceived, truth) = (b.perceived, b.truth);
    if scene.noise > 0.0 {
        for (p, t) in perceived.iter_mut().zip(&truth) {
            *p = noisy(&mut rng, &t.state, scene.noise);
        }
    }
    (SpurScene { id: scene.id, environment: env, noise: scene.noise, ego: scene.ego, perceived, truth }, index)
}

/// Replaces the perceived states by noisy detections of the truth.
fn apply_noise(scene: &mut SpurScene, seed: u64, noise: f64) {
    if noise <= 0.0 {
        return;
    }
    scene.noise = noise;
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

/// The non-causal categories an insertion draws from, uniformly.
pub const INSERTABLE: [Category; 3] = [Category::Tree, Category::Mailbox, Category::Billboard];

/// The insertion probe: the scene plus "one further irrelevant object at a
/// lateral offset sampled clear of the corridor" (paper Sec. IV-B): a tree,
/// mailbox or billboard drawn uniformly, with that category's size and
/// appearance model, static, at x in [10, 50] m and a centre |y| uniform from
/// the lane edge plus its half-width (its inner edge clear of the lane) to
/// [`INSERTED_MAX_OFFSET_M`], detected with the noise level of the set the
/// scene was generated in (`config`, whose seed draws it). It is appended
/// last, so the original agents keep their indices. Its role is its
/// category's in the scene's environment.
pub fn with_inserted_object(scene: &SpurScene, config: &SpurGenConfig) -> SpurScene {
    let (seed, noise) = (config.seed, config.noise);
    let mut rng = stream_rng(seed, stream::INSERT ^ noise.to_bits(), scene.id as u64);
    let mut out = scene.clone();
    let category = INSERTABLE[(rng.random::<f64>() * INSERTABLE.len() as f64) as usize % INSERTABLE.len()];
    let size = static_size(category);
    let s = side(&mut rng);
    let x = uniform(&mut rng, 10.0, 50.0);
    let y = s * uniform(&mut rng, LANE_HALF_WIDTH_M + 0.5 * size.1, INSERTED_MAX_OFFSET_M);
    let appearance = static_appearance(&mut rng, category);
    let mut b =
        Builder { rng: &mut rng, env: scene.environment, weights: ClassWeights::default(), perceived: Vec::new(), truth: Vec::new() };
    b.push(category, Placement::Inserted, x, y, size, (0.0, 0.0), appearance);
    let (mut perceived, truth) = (b.perceived, b.truth);
    if noise > 0.0 {
        perceived[0] = noisy(&mut rng, &truth[0].state, noise);
    }
    out.perceived.extend(perceived);
    out.truth.extend(truth);
    out
}

/// How much speed the in-path agent loses when it brakes for CRI: a firm
/// 4 m/s^2 brake held over one 0.5 s plan step.
pub const LEAD_BRAKE_SPEED_DROP_MPS: f64 = 2.0;

/// The causal-link perturbation of CRI, "lead-vehicle braking" (paper Sec.
/// IV-B): the in-path agent brakes - its speed drops by
/// [`LEAD_BRAKE_SPEED_DROP_MPS`], floored at 0 - where it is; braking moves
/// no one. The expected response is less progress along x; a lead beyond
/// the planner's reaction, before and after, draws none.
pub fn with_braking_lead(scene: &SpurScene, lead: usize) -> SpurScene {
    let mut out = scene.clone();
    if let Some(p) = out.perceived.get_mut(lead) {
        let speed = p.speed_mps();
        if speed > 0.0 {
            let scale = (speed - LEAD_BRAKE_SPEED_DROP_MPS).max(0.0) / speed;
            p.vx_mps *= scale;
            p.vy_mps *= scale;
        }
    }
    out
}

/// The environment CCS shifts a scene to: "day -> night" (paper Sec. IV-B)
/// for sunny scenes; rain and night scenes swap.
pub fn shifted_environment(env: Environment) -> Environment {
    match env {
        Environment::Sunny | Environment::Rain => Environment::Night,
        Environment::Night => Environment::Rain,
    }
}

/// The distribution-shift perturbation of CCS: the same causal layout
/// rendered in the shifted environment, with that environment's confidence
/// and clutter model, and where each agent of `scene` is in it ([`render_in`]).
pub fn with_environment_shift(scene: &SpurScene, seed: u64) -> (SpurScene, Vec<Option<usize>>) {
    render_in(scene, shifted_environment(scene.environment), seed)
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn a_set_is_checked_at_construction_and_keeps_its_noise_across_seeds() {
        for bad in [f64::NAN, f64::INFINITY, -0.5, 1e300, MAX_NOISE_M + 0.001] {
            let err = SpurGenConfig::new(3, 0, bad).unwrap_err();
            assert_eq!(err.names(), vec!["noise"], "{err}");
        }
        // Natively the refused number has an exponent; in wasm it is written
        // out (params::plain_or_exponent: the page never sends one this large).
        let refused = SpurGenConfig::new(3, 0, 1e300).unwrap_err().to_string();
        #[cfg(not(target_arch = "wasm32"))]
        assert_eq!(refused, "noise must be a number from 0 to 100, got 1e300");
        #[cfg(target_arch = "wasm32")]
        assert_eq!(refused, format!("noise must be a number from 0 to 100, got 1{}", "0".repeat(300)));
        assert!(SpurGenConfig::new(3, 0, MAX_NOISE_M).is_ok());
        assert_eq!(SpurGenConfig::new(MAX_SCENES + 1, 0, 0.0).unwrap_err().names(), vec!["scenes"]);
        assert!(SpurGenConfig::new(MAX_SCENES, 0, 0.0).is_ok());
        let noisy = SpurGenConfig::new(3, 0, 1.5).unwrap();
        let other = noisy.with_seed(7);
        assert_eq!((other.scenes(), other.seed(), other.noise()), (3, 7, 1.5));
        assert_eq!(SpurGenConfig::new(3, 7, 0.0).unwrap(), SpurGenConfig::clean(3, 7));
        // The noise reaches the perceived states: the same seed's clean and noisy sets differ.
        assert_ne!(generate(&other)[0].perceived, generate(&SpurGenConfig::clean(3, 7))[0].perceived);
    }

    #[test]
    fn environments_split_round_robin() {
        let scenes = generate(&SpurGenConfig::clean(400, 0));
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
        for s in generate(&SpurGenConfig::clean(60, 2)) {
            for t in s.truth.iter().filter(|t| t.category == Category::Billboard) {
                assert_eq!(t.role == Role::Spurious, s.environment == Environment::Sunny);
            }
        }
    }

    #[test]
    fn inserted_objects_are_non_causal_static_clear_of_the_lane_and_last() {
        let mut seen = std::collections::BTreeSet::new();
        for i in 0..60 {
            let s = generate_scene(0, i);
            let plus = with_inserted_object(&s, &SpurGenConfig::clean(60, 0));
            assert_eq!(plus.perceived.len(), s.perceived.len() + 1);
            assert_eq!(&plus.truth[..s.truth.len()], &s.truth[..]);
            let t = plus.truth.last().unwrap();
            assert_eq!(t.placement, Placement::Inserted);
            assert_eq!(t.role, role_of(t.category, s.environment));
            assert!(INSERTABLE.contains(&t.category) && t.state.speed_mps() == 0.0);
            let (_, half_y) = t.state.half_extents_m();
            assert!(t.state.y_m.abs() - half_y >= LANE_HALF_WIDTH_M - 1e-12 && t.state.y_m.abs() <= INSERTED_MAX_OFFSET_M);
            seen.insert(t.category.name());
        }
        assert_eq!(seen.len(), 3, "every non-causal category is drawn");
    }

    #[test]
    fn every_constant_has_a_value_and_a_reason() {
        let constants = generator_constants();
        assert!(constants.len() > 20);
        for k in &constants {
            assert!(!k.name.is_empty() && !k.value.is_empty() && k.reason.len() > 10, "{k:?}");
        }
        let mailbox = constants.iter().find(|k| k.name == "mailbox").unwrap();
        assert_eq!(mailbox.value, P_MAILBOX.to_string(), "values are read off the constants themselves");
        let night = constants.iter().find(|k| k.name == "confidence, vehicle").unwrap();
        assert!(night.value.contains("night [0.65, 0.88]"), "{}", night.value);
    }

    #[test]
    fn a_render_keeps_the_layout_and_redraws_confidence_and_clutter() {
        for i in 0..30 {
            let s = generate_scene(5, i);
            let (same, index) = render_in(&s, s.environment, 5);
            assert_eq!((same, index.iter().all(Option::is_some)), (s.clone(), true));
            for env in Environment::ALL.into_iter().filter(|&e| e != s.environment) {
                let (r, index) = render_in(&s, env, 5);
                assert_eq!((r.environment, r.ego, r.id), (env, s.ego, s.id));
                assert_eq!(render_in(&s, env, 5).0, r, "deterministic");
                for (t, at) in s.truth.iter().zip(&index) {
                    match at {
                        Some(k) => {
                            let u = &r.truth[*k];
                            assert_eq!((u.category, u.placement, u.appearance), (t.category, t.placement, t.appearance));
                            assert_eq!(
                                (u.state.x_m, u.state.y_m, u.state.vx_mps, u.state.vy_mps),
                                (t.state.x_m, t.state.y_m, t.state.vx_mps, t.state.vy_mps)
                            );
                            assert_eq!(u.role, role_of(u.category, env));
                            let (lo, hi) = sunny_confidence(u.category);
                            let drop = confidence_drop(env);
                            assert!(u.state.confidence >= lo - drop && u.state.confidence <= hi - 0.5 * drop);
                        }
                        None => assert_eq!(t.category, Category::Tree, "only clutter is dropped"),
                    }
                }
                let causal = |sc: &SpurScene| sc.truth.iter().filter(|t| t.role == Role::Causal).count();
                assert_eq!(causal(&r), causal(&s), "the causal layout is kept");
            }
        }
        assert_eq!(shifted_environment(Environment::Sunny), Environment::Night);
        assert_eq!(shifted_environment(Environment::Night), Environment::Rain);
        assert_eq!(shifted_environment(Environment::Rain), Environment::Night);
    }
}
