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

use crate::method::physics::{ClassWeights, LANE_HALF_WIDTH_M};
use crate::scene::{AgentState, AuditScene, EgoState};

/// Waypoints of a plan, and their spacing (the nuScenes convention: 3 s at 0.5 s).
pub const PLAN_STEPS: usize = 6;
pub const PLAN_DT_S: f64 = 0.5;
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
        let x = uniform(self.rng, 5.0, 60.0);
        let y = s * uniform(self.rng, 4.0, 12.0);
        let appearance = self.rng.random::<f64>();
        self.push(Category::Tree, Placement::OffPath, x, y, (1.2, 1.2), (0.0, 0.0), appearance);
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
    for _ in 0..tree_count(b.rng, env) {
        b.push_tree();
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
pub fn apply_noise(scene: &mut SpurScene, seed: u64, noise: f64) {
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

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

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
}
