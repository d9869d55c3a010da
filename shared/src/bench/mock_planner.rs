//! SpurGen's mock planners (paper Sec. V-A): frozen planners that brake for
//! the causal hazards, with night-pedestrian and rain-cut-in caution, and
//! carry the two injected shortcuts (the mailbox everywhere, the billboard in
//! sunny scenes); four variants span weak to strong spurious reliance and a
//! causal-heavy regime (the planner x module matrix).

use serde::Serialize;

use crate::bench::spurgen::{Environment, GeneratorConstant, PLAN_DT_S, PLAN_STEPS, SpurScene};
use crate::method::physics::{LANE_HALF_WIDTH_M, PhysicsConfig, time_to_collision_s};
use crate::planner::{Fill, PlanBatch, PlanError, Planner, RemovalBatch};
use crate::scene::{AgentState, EgoState};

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

/// The mock planners' constants with their reasons (the second half of the
/// generator-constants table).
pub fn planner_constants() -> Vec<GeneratorConstant> {
    let gains = |v: PlannerVariant| {
        let g = MockPlannerGains::of(v);
        format!("{}: hazard {}, mailbox {}, billboard {}", v.name(), g.hazard_mps2, g.mailbox_mps2, g.billboard_mps2)
    };
    let base = MockPlannerGains::of(PlannerVariant::Default);
    let c = |name, value: String, reason| GeneratorConstant { name, value, reason };
    vec![
        c(
            "planner gains (m/s^2 at full hazard / unit appearance)",
            PlannerVariant::ALL.map(gains).join("; "),
            "Paper Sec. VI-C: four variants from weak to strong spurious reliance and a causal-heavy regime; the values are chosen, the paper gives none.",
        ),
        c(
            "night-pedestrian and rain-cut-in caution",
            format!("+{} and +{} of the hazard response", base.night_pedestrian_caution, base.rain_cut_in_caution),
            "Paper: extra caution for pedestrians at night and for cut-in vehicles in rain.",
        ),
        c(
            "planner reaction horizon",
            format!("{} s (hazard = 1 - TTC / horizon, 0.3 m lateral safety margin)", base.reaction_horizon_s),
            "Chosen: longer than the prior's T_max of 4 s, so the planner reacts to leads the prior still calls non-urgent.",
        ),
        c("trust in a detection", "confidence / 0.6, at most 1".into(), "Chosen: a planner discounts unsure detections."),
        c(
            "shortcut reach",
            "objects 0-70 m ahead".into(),
            "Chosen: beyond the corridor's 60 m, so the shortcut also fires where physics sees nothing.",
        ),
        c(
            "give-way and deceleration limit",
            format!("{} m, {} m/s^2", base.give_way_m, base.max_decel_mps2),
            "Chosen: a small lateral yield to cut-ins; a hard-braking limit.",
        ),
    ]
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
        let config = PhysicsConfig::default();
        time_to_collision_s(&config, ego, &agent).map_or(0.0, |ttc| (1.0 - ttc / self.gains.reaction_horizon_s).clamp(0.0, 1.0))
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
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use crate::bench::spurgen::{Category, generate_scene};
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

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
