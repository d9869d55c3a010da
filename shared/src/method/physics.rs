//! The physics-geometric prior rho (paper Eq. 6):
//! `rho = c * max(pi, tau) * omega`, read off the agent's box, velocity,
//! class and confidence, never off training statistics.
//!
//! - `pi`, path relevance: the overlap of the agent's true lateral extent,
//!   now and along its constant-velocity forecast over a short horizon, with
//!   the ego's drivable corridor, for forecast positions that lie ahead of
//!   the ego rear and within the look-ahead distance (the largest over the
//!   forecast). The corridor is graded, not a yes/no test: its weight is 1
//!   within the lane half-width `W` and falls linearly to 0 over a soft
//!   margin `m` beyond it, so an object just outside the lane edge is a
//!   little relevant and one `m` beyond it not at all. `pi` is the
//!   weighted overlap over the smaller of the agent's and the lane's widths,
//!   clipped to 1; `m = 0` gives the hard corridor.
//! - `tau`, urgency: `clip(1 - TTC / T_max, 0, 1)`, where TTC is the first time
//!   the agent's box and the ego's box (both moving at constant velocity)
//!   overlap. Static off-path or diverging agents never meet the ego: TTC is
//!   infinite and tau is 0.
//! - `omega`, the class weight: vulnerable road users weigh most.
//! - `c`, detection confidence.
//!
//! ## Reach
//! The paper states no look-ahead and no T_max (Eq. 6 names T_max only).
//! The fixed reach takes 60 m and 4 s, numbers for urban speeds, at every
//! speed, as CADET did before issue 14. On a highway a slow lead 80 m ahead
//! of an ego at 25 m/s is what the plan must answer, yet it gets pi = 0 and
//! tau = 0 from them (issue 14).
//! [`Reach::Speed`] lets both follow the ego's forward speed
//! v: the corridor reaches as far as the ego travels over the plan horizon
//! T plus its braking distance at a deceleration a, `v T + v^2 / (2 a)`,
//! and T_max is that distance in time at v, `T + v / (2 a)`, so a static
//! obstacle at the corridor's end has tau = 0 and tau grows as it nears.
//! The fixed constants are the floor: T_max grows past 4 s from 6.8 m/s
//! (T + v / (2 a) = 4 s at T = 3 s, a = 3.4 m/s^2) and the look-ahead past
//! 60 m from 12.4 m/s, so on SpurGen's 11-15 m/s both are somewhat longer
//! (they change its tables by at most 0.008).
//!
//! [`Reach::Closing`] adds anticipation: an agent the ego would meet at
//! constant velocity (a finite TTC: a slower lead in the lane, an oncoming
//! car) is on the path however far ahead it is, so its path relevance is
//! its corridor overlap with no look-ahead cap; everything else is as under
//! [`Reach::Speed`]. A planner that eases off early for a slow lead it will
//! reach, as the IDM drivers of highway-env do (their interaction term has
//! no cut-off), answers a cause; collision physics over the plan horizon
//! alone calls that lead irrelevant (issue 14: slow leads 101-144 m ahead,
//! rho = 0 under `speed`, flagged). It is the default: on SpurGen and the
//! fixture frames it gives the speed reach's numbers exactly (no agent
//! there is met beyond the corridor), on the highway heads it protects the
//! leads they rightly answer.

use serde::{Deserialize, Serialize};

use crate::params::{ParamError, UnknownName};
use crate::scene::{AgentState, EGO_BOX, EgoState};

/// The drivable corridor's half-width (paper Sec. V-B: "a lane half-width of
/// 2 m"); SpurGen builds its road with the same lane.
pub const LANE_HALF_WIDTH_M: f64 = 2.0;

/// The corridor's soft margin beyond the lane edge, over which path
/// relevance falls from 1 to 0. 1.5 m: the paper states that "objects beyond
/// 3.5 m of lateral offset carry rho = 0" (Sec. VI-C) with its 2 m lane
/// half-width, and that the edge-of-lane mailbox has an intermediate rho.
pub const CORRIDOR_SOFT_MARGIN_M: f64 = 1.5;

/// The plan horizon the reach is derived from: 6 waypoints at 0.5 s, the
/// contract's plan (DESIGN.md section 3).
pub const PLAN_HORIZON_S: f64 = 3.0;

/// The braking deceleration of the reach: 3.4 m/s^2, the rate AASHTO's
/// stopping sight distance assumes for a driver braking for an object ahead
/// (A Policy on Geometric Design of Highways and Streets, sec. 3.2.2).
pub const BRAKE_DECEL_MPS2: f64 = 3.4;

/// How far ahead the prior reaches: the corridor's look-ahead and T_max.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Reach {
    /// The constants `lookahead_m`, `ttc_max_s` at every speed.
    Fixed,
    /// Following the ego's speed v: look-ahead `max(lookahead_m, v T + v^2/(2a))`,
    /// T_max `max(ttc_max_s, T + v/(2a))` (module docs).
    Speed,
    /// [`Reach::Speed`], and an agent the ego meets at constant velocity is
    /// on the path at any distance (module docs; the default).
    #[default]
    Closing,
}

impl Reach {
    /// Every reach, the default first.
    pub const ALL: [Self; 3] = [Self::Closing, Self::Speed, Self::Fixed];

    pub fn name(self) -> &'static str {
        match self {
            Self::Fixed => "fixed",
            Self::Speed => "speed",
            Self::Closing => "closing",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.name() == name)
    }

    /// By name, or why not (every name listed).
    pub fn parse(name: &str) -> Result<Self, UnknownName> {
        Self::from_name(name).ok_or_else(|| UnknownName::new("reach", name, Self::ALL.map(Self::name)))
    }

    /// One line for reports: which reach the prior used.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Fixed => "fixed reach: corridor 60 m, T_max 4 s at every speed",
            Self::Speed => "speed-following reach: corridor max(60 m, v*3 s + v^2/(2*3.4 m/s^2)), T_max max(4 s, 3 s + v/(2*3.4 m/s^2))",
            Self::Closing => {
                "closing reach: the speed-following reach (corridor max(60 m, v*3 s + v^2/(2*3.4 m/s^2)), T_max max(4 s, 3 s + v/(2*3.4 m/s^2))), and an agent the ego meets at constant velocity is on the path however far ahead"
            }
        }
    }
}

/// Physics-prior parameters as a user writes them; [`PhysicsConfig::check`]
/// turns them into [`PhysicsParams`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PhysicsConfig {
    /// Half-width of the ego drivable corridor (paper: 2 m).
    pub lane_half_width_m: f64,
    /// Beyond the lane edge, path relevance falls linearly to 0 over this
    /// distance ([`CORRIDOR_SOFT_MARGIN_M`]; 0: the hard corridor).
    pub soft_margin_m: f64,
    /// Horizon of the constant-velocity forecast used for path relevance.
    pub forecast_horizon_s: f64,
    /// Step of that forecast.
    pub forecast_step_s: f64,
    /// How far ahead the corridor reaches (under the speed-following
    /// reaches: at least).
    pub lookahead_m: f64,
    /// T_max of the urgency term (under the speed-following reaches: at least).
    pub ttc_max_s: f64,
    /// Fixed, or following the ego's speed.
    pub reach: Reach,
    /// T of the speed-following reach.
    pub plan_horizon_s: f64,
    /// a of the speed-following reach.
    pub brake_decel_mps2: f64,
    /// Ego box used for TTC (default [`EGO_BOX`], SparseDrive's).
    pub ego_length_m: f64,
    pub ego_width_m: f64,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            lane_half_width_m: LANE_HALF_WIDTH_M,
            soft_margin_m: CORRIDOR_SOFT_MARGIN_M,
            forecast_horizon_s: 2.0,
            forecast_step_s: 0.5,
            lookahead_m: 60.0,
            ttc_max_s: 4.0,
            reach: Reach::default(),
            plan_horizon_s: PLAN_HORIZON_S,
            brake_decel_mps2: BRAKE_DECEL_MPS2,
            ego_length_m: EGO_BOX.length_m,
            ego_width_m: EGO_BOX.width_m,
        }
    }
}

impl PhysicsConfig {
    /// The defaults with the fixed reach.
    pub fn fixed() -> Self {
        Self { reach: Reach::Fixed, ..Self::default() }
    }

    /// The corridor's look-ahead (m) and T_max (s) for an ego moving forward
    /// at `ego_forward_mps` (negative counts as standing still).
    pub fn reach_at(&self, ego_forward_mps: f64) -> (f64, f64) {
        match self.reach {
            Reach::Fixed => (self.lookahead_m, self.ttc_max_s),
            Reach::Speed | Reach::Closing => {
                let v = if ego_forward_mps.is_finite() { ego_forward_mps.max(0.0) } else { 0.0 };
                let stopping_s = v / (2.0 * self.brake_decel_mps2);
                let lookahead_m = v * (self.plan_horizon_s + stopping_s);
                (self.lookahead_m.max(lookahead_m), self.ttc_max_s.max(self.plan_horizon_s + stopping_s))
            }
        }
    }

    pub fn check(self) -> Result<PhysicsParams, ParamError> {
        let positive = [
            ("plan_horizon_s", self.plan_horizon_s),
            ("brake_decel_mps2", self.brake_decel_mps2),
            ("lane_half_width_m", self.lane_half_width_m),
            ("forecast_step_s", self.forecast_step_s),
            ("lookahead_m", self.lookahead_m),
            ("ttc_max_s", self.ttc_max_s),
            ("ego_length_m", self.ego_length_m),
            ("ego_width_m", self.ego_width_m),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(ParamError::NotPositive { name, value });
            }
        }
        for (name, value) in [("forecast_horizon_s", self.forecast_horizon_s), ("soft_margin_m", self.soft_margin_m)] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ParamError::Negative { name, value });
            }
        }
        Ok(PhysicsParams { config: self })
    }
}

/// Validated physics-prior parameters. Construct with
/// [`PhysicsConfig::check`] or take [`PhysicsParams::default`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
#[serde(transparent)]
pub struct PhysicsParams {
    config: PhysicsConfig,
}

impl PhysicsParams {
    pub fn config(&self) -> &PhysicsConfig {
        &self.config
    }

    /// The prior with the fixed reach, validated.
    pub fn fixed() -> Self {
        Self { config: PhysicsConfig::fixed() }
    }

    /// The same prior with another reach.
    #[must_use]
    pub fn with_reach(self, reach: Reach) -> Self {
        Self { config: PhysicsConfig { reach, ..self.config } }
    }

    pub fn reach(&self) -> Reach {
        self.config.reach
    }
}

/// Class weights omega. Unknown classes get `default_weight`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassWeights {
    pub vulnerable: f64,
    pub vehicle: f64,
    pub static_object: f64,
    pub default_weight: f64,
}

impl Default for ClassWeights {
    /// Vulnerable road users 1.0, vehicles 0.9, static road furniture 0.6:
    /// a pedestrian at a given distance and overlap is the more plausible
    /// cause of a brake, and a static object can only matter when it is
    /// actually in the path (then TTC and overlap carry it).
    fn default() -> Self {
        Self { vulnerable: 1.0, vehicle: 0.9, static_object: 0.6, default_weight: 0.6 }
    }
}

impl ClassWeights {
    /// Weight of a class by name: SpurGen's categories and the ten nuScenes
    /// detection classes are known.
    pub fn weight(&self, class_name: &str) -> f64 {
        match class_name {
            "pedestrian" | "bicycle" | "motorcycle" | "cyclist" => self.vulnerable,
            "vehicle" | "car" | "truck" | "bus" | "trailer" | "construction_vehicle" => self.vehicle,
            "tree" | "mailbox" | "billboard" | "barrier" | "traffic_cone" => self.static_object,
            _ => self.default_weight,
        }
    }
}

/// Every term of the prior for one agent, as the audit reports it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PhysicsTerms {
    pub path_relevance: f64,
    /// `None` when the agent never meets the ego (not closing).
    pub ttc_s: Option<f64>,
    pub urgency: f64,
    pub class_weight: f64,
    pub confidence: f64,
    pub rho: f64,
}

/// The prior rho and its terms for one agent.
pub fn prior(params: &PhysicsParams, ego: &EgoState, agent: &AgentState) -> PhysicsTerms {
    let p = &params.config;
    // One sin/cos pair per agent: both terms need the box's extents.
    let half = agent.half_extents_m();
    let (lookahead_m, ttc_max_s) = p.reach_at(ego.vx_mps);
    let ttc_s = time_to_collision_with(p, ego, agent, half);
    // Under the closing reach a lead the ego will meet is on the path
    // wherever it is; the look-ahead caps only the others.
    let lookahead_m = if p.reach == Reach::Closing && ttc_s.is_some() { f64::INFINITY } else { lookahead_m };
    let path_relevance = path_relevance(p, lookahead_m, agent, half);
    let urgency = ttc_s.map_or(0.0, |ttc| (1.0 - ttc / ttc_max_s).clamp(0.0, 1.0));
    let confidence = sanitize_unit(agent.confidence);
    let class_weight = sanitize_unit(agent.class_weight);
    let rho = (confidence * path_relevance.max(urgency) * class_weight).clamp(0.0, 1.0);
    PhysicsTerms { path_relevance, ttc_s, urgency, class_weight, confidence, rho }
}

/// NaN becomes 0 (no evidence), everything else is clipped to [0, 1]. Frame
/// readers reject NaN before it gets here; this keeps the prior total.
fn sanitize_unit(value: f64) -> f64 {
    if value.is_nan() { 0.0 } else { value.clamp(0.0, 1.0) }
}

fn path_relevance(p: &PhysicsConfig, lookahead_m: f64, agent: &AgentState, (half_x, half_y): (f64, f64)) -> f64 {
    let ego_rear_m = -0.5 * p.ego_length_m;
    let steps = if p.forecast_horizon_s > 0.0 { (p.forecast_horizon_s / p.forecast_step_s).floor() as usize } else { 0 };
    let mut best: f64 = 0.0;
    for k in 0..=steps {
        let t = k as f64 * p.forecast_step_s;
        let x = agent.x_m + agent.vx_mps * t;
        let y = agent.y_m + agent.vy_mps * t;
        let ahead = x + half_x >= ego_rear_m && x - half_x <= lookahead_m;
        if !ahead {
            continue;
        }
        let overlap = corridor_weight_integral(p, y + half_y) - corridor_weight_integral(p, y - half_y);
        if overlap <= 0.0 {
            continue;
        }
        // Fraction of the smaller of the two widths: an agent narrower than
        // the lane that sits wholly inside it is fully relevant.
        let reference = (2.0 * half_y).min(2.0 * p.lane_half_width_m).max(1e-6);
        best = best.max((overlap / reference).min(1.0));
    }
    if best.is_nan() { 0.0 } else { best }
}

/// `integral from 0 to y of w(s) ds` for the corridor weight `w`: 1 for
/// `|s| <= W`, `1 - (|s| - W) / m` up to `W + m`, 0 beyond (odd in `y`).
fn corridor_weight_integral(p: &PhysicsConfig, lateral_m: f64) -> f64 {
    let (half_width, margin) = (p.lane_half_width_m, p.soft_margin_m);
    let offset = lateral_m.abs();
    let value = if offset <= half_width {
        offset
    } else if offset < half_width + margin {
        let beyond = offset - half_width;
        half_width + beyond - beyond * beyond / (2.0 * margin)
    } else {
        half_width + 0.5 * margin
    };
    value.copysign(lateral_m)
}

/// First time >= 0 at which the agent's box and the ego's box overlap, both
/// moving at constant velocity, with the boxes' extents on the ego axes.
pub fn time_to_collision_s(p: &PhysicsConfig, ego: &EgoState, agent: &AgentState) -> Option<f64> {
    time_to_collision_with(p, ego, agent, agent.half_extents_m())
}

fn time_to_collision_with(p: &PhysicsConfig, ego: &EgoState, agent: &AgentState, (half_x, half_y): (f64, f64)) -> Option<f64> {
    let reach_x = half_x + 0.5 * p.ego_length_m;
    let reach_y = half_y + 0.5 * p.ego_width_m;
    let (x_from, x_to) = contact_interval(agent.x_m, agent.vx_mps - ego.vx_mps, reach_x)?;
    let (y_from, y_to) = contact_interval(agent.y_m, agent.vy_mps - ego.vy_mps, reach_y)?;
    let from = x_from.max(y_from).max(0.0);
    let to = x_to.min(y_to);
    (from <= to && from.is_finite()).then_some(from)
}

/// Times t at which `|position + velocity * t| <= reach`.
fn contact_interval(position: f64, velocity: f64, reach: f64) -> Option<(f64, f64)> {
    if velocity.abs() < 1e-9 {
        return (position.abs() <= reach).then_some((f64::NEG_INFINITY, f64::INFINITY));
    }
    let a = (-reach - position) / velocity;
    let b = (reach - position) / velocity;
    let (from, to) = if a <= b { (a, b) } else { (b, a) };
    (to >= 0.0).then_some((from, to))
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    fn agent(x: f64, y: f64, vx: f64, vy: f64) -> AgentState {
        AgentState { x_m: x, y_m: y, length_m: 4.0, width_m: 2.0, yaw_rad: 0.0, vx_mps: vx, vy_mps: vy, confidence: 0.9, class_weight: 0.9 }
    }

    const EGO: EgoState = EgoState { vx_mps: 10.0, vy_mps: 0.0 };

    #[test]
    fn the_reach_descriptions_quote_the_constants_in_force() {
        // describe() spells the numbers out (a &'static str for clap and the
        // reports): this keeps them from drifting when a constant changes.
        let constants = PhysicsConfig::fixed();
        let fixed = Reach::Fixed.describe();
        assert!(
            fixed.contains(&format!("corridor {} m", constants.lookahead_m)) && fixed.contains(&format!("T_max {} s", constants.ttc_max_s)),
            "{fixed}"
        );
        for following in [Reach::Speed.describe(), Reach::Closing.describe()] {
            for quoted in [
                format!("max({} m, v*{} s + v^2/(2*{} m/s^2))", constants.lookahead_m, PLAN_HORIZON_S, BRAKE_DECEL_MPS2),
                format!("max({} s, {} s + v/(2*{} m/s^2))", constants.ttc_max_s, PLAN_HORIZON_S, BRAKE_DECEL_MPS2),
            ] {
                assert!(following.contains(&quoted), "{following} lacks {quoted}");
            }
        }
    }

    #[test]
    fn in_path_lead_is_fully_relevant_and_ttc_is_gap_over_closing_speed() {
        let p = PhysicsParams::fixed();
        // Gap between boxes: 30 - 2 (agent half length) - 2.042 (ego half length).
        let t = prior(&p, &EGO, &agent(30.0, 0.0, 4.0, 0.0));
        assert!((t.path_relevance - 1.0).abs() < 1e-12);
        let expected_ttc = (30.0 - 2.0 - 2.042) / 6.0;
        assert!((t.ttc_s.unwrap() - expected_ttc).abs() < 1e-9);
        // urgency clip(1 - 4.326/4) = 0; rho = 0.9 * max(1, 0) * 0.9.
        assert!(t.urgency.abs() < 1e-12);
        assert!((t.rho - 0.81).abs() < 1e-12);
    }

    #[test]
    fn the_path_runs_from_the_ego_rear_to_the_look_ahead_box_extents_included() {
        // Static agents 4 m long (half 2 m) in the lane, fixed reach: the ego's
        // rear is at -2.042 m, the look-ahead ends at 60 m.
        let p = PhysicsParams::fixed();
        let relevance = |x: f64, vx: f64| prior(&p, &EGO, &agent(x, 0.0, vx, 0.0)).path_relevance;
        assert_eq!(relevance(-4.0, 0.0), 1.0, "its front at -2.0 m reaches past the ego's rear");
        assert_eq!(relevance(-4.1, 0.0), 0.0, "its front at -2.1 m stays behind the rear");
        assert_eq!(relevance(61.9, 0.0), 1.0, "its rear at 59.9 m is within the look-ahead");
        assert_eq!(relevance(62.1, 0.0), 0.0);
        // The forecast moves it: from 66 m at -2 m/s its rear reaches 60 m at 2 s.
        assert_eq!(relevance(66.0, 0.0), 0.0);
        assert_eq!(relevance(66.0, -2.0), 1.0);
    }

    #[test]
    fn time_to_collision_counts_the_egos_lateral_motion() {
        // The ego drifts left at 2 m/s towards a static agent 5 m to its left,
        // beside it: contact when 5 - 2 t = 1.0 + 0.925 (the half widths).
        let ego = EgoState { vx_mps: 0.0, vy_mps: 2.0 };
        let ttc = time_to_collision_s(PhysicsParams::default().config(), &ego, &agent(0.0, 5.0, 0.0, 0.0));
        assert!((ttc.unwrap() - (5.0 - 1.0 - 0.5 * EGO_BOX.width_m) / 2.0).abs() < 1e-12, "{ttc:?}");
        let away = EgoState { vx_mps: 0.0, vy_mps: -2.0 };
        assert_eq!(time_to_collision_s(PhysicsParams::default().config(), &away, &agent(0.0, 5.0, 0.0, 0.0)), None);
    }

    #[test]
    fn static_off_path_object_has_zero_prior() {
        let p = PhysicsParams::default();
        // Lateral extent [5, 7]: beyond the lane edge and its soft margin.
        let t = prior(&p, &EGO, &agent(20.0, 6.0, 0.0, 0.0));
        assert_eq!(t.path_relevance, 0.0);
        assert_eq!(t.ttc_s, None);
        assert_eq!(t.rho, 0.0);
    }

    fn hard_corridor() -> PhysicsParams {
        PhysicsConfig { soft_margin_m: 0.0, ..PhysicsConfig::default() }.check().unwrap()
    }

    #[test]
    fn lane_edge_overlap_is_a_fraction() {
        // Hard corridor: lateral extent [2.5 - 1, 2.5 + 1] against [-2, 2]:
        // overlap 0.5 m of a 2 m wide agent.
        let still = EgoState { vx_mps: 0.0, vy_mps: 0.0 };
        let t = prior(&hard_corridor(), &still, &agent(20.0, 2.5, 0.0, 0.0));
        assert!((t.path_relevance - 0.25).abs() < 1e-12);
        // Soft margin 1.5 m: the part in [2, 3.5] weighs 1 - (s - 2) / 1.5.
        // Inside: 0.5 m. Margin: integral over [2, 3.5] of the weight = 0.75.
        // (0.5 + 0.75) / 2 m = 0.625.
        let t = prior(&PhysicsParams::default(), &still, &agent(20.0, 2.5, 0.0, 0.0));
        assert!((t.path_relevance - 0.625).abs() < 1e-12);
    }

    #[test]
    fn near_edge_objects_get_small_relevance_and_beyond_the_margin_none() {
        let p = PhysicsParams::default();
        let still = EgoState { vx_mps: 0.0, vy_mps: 0.0 };
        let post = |y: f64| AgentState { width_m: 0.5, length_m: 0.5, ..agent(20.0, y, 0.0, 0.0) };
        // A 0.5 m post with its inner edge 0.25 m outside the lane: extent
        // [2.25, 2.75], weight 1 - (s - 2) / 1.5 averaged = 1 - 0.5 / 1.5.
        let t = prior(&p, &still, &post(2.5));
        assert!((t.path_relevance - (1.0 - 0.5 / 1.5)).abs() < 1e-12);
        // Its inner edge at 3.5 m: no weight left.
        assert_eq!(prior(&p, &still, &post(3.75)).path_relevance, 0.0);
        assert_eq!(prior(&hard_corridor(), &still, &post(2.5)).path_relevance, 0.0);
        // Relevance never grows as the post moves out.
        let mut last = 1.0;
        for k in 0..40 {
            let r = prior(&p, &still, &post(1.5 + 0.06 * f64::from(k))).path_relevance;
            assert!(r <= last + 1e-12 && (0.0..=1.0).contains(&r));
            last = r;
        }
    }

    #[test]
    fn forecast_brings_a_cut_in_into_the_corridor() {
        let p = PhysicsParams::default();
        // y = 4 moving at -1.5 m/s: at t = 2 s its centre is at y = 1, inside.
        let t = prior(&p, &EGO, &agent(25.0, 4.0, 10.0, -1.5));
        assert!((t.path_relevance - 1.0).abs() < 1e-12);
        // Same speed as the ego longitudinally, so TTC comes from the lateral
        // approach: |4 - 1.5 t| <= 1 + 0.925 once t >= 1.383 s, but x never
        // closes (25 > reach) so they never meet.
        assert_eq!(t.ttc_s, None);
    }

    #[test]
    fn urgency_follows_ttc() {
        let p = PhysicsParams::fixed();
        // Static object in path 14.042 m + 2 m ahead: gap 10 m at 10 m/s => TTC 1 s.
        let t = prior(&p, &EGO, &agent(14.042, 0.0, 0.0, 0.0));
        assert!((t.ttc_s.unwrap() - 1.0).abs() < 1e-9);
        assert!((t.urgency - 0.75).abs() < 1e-9);
    }

    #[test]
    fn speed_following_reach_is_plan_distance_plus_braking_distance_over_the_fixed_floor() {
        let speed = PhysicsConfig { reach: Reach::Speed, ..PhysicsConfig::default() };
        // Standing still and at urban speed: the fixed constants.
        assert_eq!(speed.reach_at(0.0), (60.0, 4.0));
        assert_eq!(speed.reach_at(-3.0), (60.0, 4.0));
        assert_eq!(speed.reach_at(f64::NAN), (60.0, 4.0));
        // 10 m/s: 10 * (3 + 10 / 6.8) = 44.7 m < 60 m; T_max 3 + 1.47 s > 4 s.
        let (l, t) = speed.reach_at(10.0);
        assert_eq!(l, 60.0);
        assert!((t - (3.0 + 10.0 / 6.8)).abs() < 1e-12);
        // 25 m/s: 75 m over the plan plus 625 / 6.8 = 91.9 m of braking.
        let (l, t) = speed.reach_at(25.0);
        assert!((l - (75.0 + 625.0 / 6.8)).abs() < 1e-9, "{l}");
        assert!((t - l / 25.0).abs() < 1e-12, "T_max is the corridor in time");
        // Where each leaves the fixed floor (the module's docs): T_max at
        // 6.8 m/s, the look-ahead at 12.43 m/s (v^2 + 20.4 v = 408).
        assert_eq!(speed.reach_at(6.79).1, 4.0);
        assert!(speed.reach_at(6.81).1 > 4.0);
        assert_eq!(speed.reach_at(12.42).0, 60.0);
        assert!(speed.reach_at(12.44).0 > 60.0);
        // Fixed: the same at every speed.
        for v in [0.0, 10.0, 25.0, 40.0] {
            assert_eq!(PhysicsConfig::fixed().reach_at(v), (60.0, 4.0));
        }
        // Monotone in speed.
        let mut last = (0.0, 0.0);
        for k in 0..60 {
            let r = speed.reach_at(f64::from(k));
            assert!(r.0 >= last.0 && r.1 >= last.1);
            last = r;
        }
    }

    #[test]
    fn a_slow_lead_beyond_the_fixed_corridor_is_seen_at_highway_speed() {
        // Ego at 25 m/s, a lead at 15 m/s 80 m ahead in the lane (issue 14's case).
        let ego = EgoState { vx_mps: 25.0, vy_mps: 0.0 };
        let lead = agent(80.0, 0.0, 15.0, 0.0);
        let fixed = prior(&PhysicsParams::fixed(), &ego, &lead);
        assert_eq!((fixed.path_relevance, fixed.urgency, fixed.rho), (0.0, 0.0, 0.0));
        let t = prior(&PhysicsParams::default(), &ego, &lead);
        assert!((t.path_relevance - 1.0).abs() < 1e-12);
        // TTC (80 - 2 - 2.042) / 10 = 7.6 s, beyond T_max 6.68 s: no urgency yet.
        assert!((t.ttc_s.unwrap() - 7.5958).abs() < 1e-9 && t.urgency == 0.0);
        assert!((t.rho - 0.81).abs() < 1e-12, "protected by the gate: {}", t.rho);
        // Closer, 50 m: TTC 4.6 s is within T_max 6.68 s; under the fixed 4 s it is not.
        let near = agent(50.0, 0.0, 15.0, 0.0);
        assert!(prior(&PhysicsParams::default(), &ego, &near).urgency > 0.3);
        assert_eq!(prior(&PhysicsParams::fixed(), &ego, &near).urgency, 0.0);
        assert_eq!(PhysicsParams::default().with_reach(Reach::Fixed), PhysicsParams::fixed());
    }

    #[test]
    fn the_closing_reach_puts_a_lead_the_ego_meets_on_the_path_at_any_distance() {
        let closing = PhysicsParams::default();
        assert_eq!(closing.reach(), Reach::Closing, "the default");
        let speed = PhysicsParams::default().with_reach(Reach::Speed);
        assert_eq!(closing.config().reach_at(25.0), speed.config().reach_at(25.0), "the same corridor for the others");
        let ego = EgoState { vx_mps: 22.0, vy_mps: 0.0 };
        // A slow lead in the lane with its rear at 148 m, beyond the speed
        // reach's corridor of 22 * (3 + 22 / 6.8) = 137.2 m.
        let lead = agent(150.0, 0.0, 9.0, 0.0);
        let s = prior(&speed, &ego, &lead);
        assert_eq!((s.path_relevance, s.urgency, s.rho), (0.0, 0.0, 0.0));
        let c = prior(&closing, &ego, &lead);
        // TTC (150 - 2 - 2.042) / 13 = 11.2 s: far beyond T_max, no urgency,
        // but the lane overlap counts: rho = 0.9 * 1 * 0.9, protected.
        assert!((c.ttc_s.unwrap() - (150.0 - 2.0 - 2.042) / 13.0).abs() < 1e-9 && c.urgency == 0.0);
        assert!((c.path_relevance - 1.0).abs() < 1e-12 && (c.rho - 0.81).abs() < 1e-12, "{c:?}");
        // A lead as fast as the ego, or faster, is never met: no change.
        for vx in [22.0, 30.0] {
            let t = prior(&closing, &ego, &agent(150.0, 0.0, vx, 0.0));
            assert_eq!((t.ttc_s, t.rho), (None, 0.0), "vx {vx}");
        }
        // A static sign on the shoulder far ahead is never met either.
        let sign = agent(150.0, 6.0, 0.0, 0.0);
        assert_eq!(prior(&closing, &ego, &sign), prior(&speed, &ego, &sign));
        // Within the corridor the two reaches agree on every agent.
        for (x, y, vx) in [(20.0, 0.0, 5.0), (40.0, 2.5, 0.0), (50.0, -3.0, 20.0), (-10.0, 0.0, 30.0)] {
            let a = agent(x, y, vx, 0.0);
            assert_eq!(prior(&closing, &ego, &a), prior(&speed, &ego, &a), "({x}, {y}, {vx})");
        }
    }

    #[test]
    fn reach_names_round_trip() {
        for r in Reach::ALL {
            assert_eq!(Reach::from_name(r.name()), Some(r));
            assert_eq!(serde_json::to_string(&r).unwrap(), format!("\"{}\"", r.name()));
        }
        assert_eq!(Reach::from_name("far"), None);
        assert_eq!(Reach::parse("far").unwrap_err().to_string(), "reach `far` is not one of closing, speed, fixed");
        assert_eq!(Reach::parse("speed"), Ok(Reach::Speed));
        assert_eq!(Reach::ALL[0], Reach::default());
        // A prior keeps the reach it was given, and its config is its own.
        let speed = PhysicsParams::default().with_reach(Reach::Speed);
        assert_eq!((speed.reach(), speed.config().reach), (Reach::Speed, Reach::Speed));
        assert_eq!(PhysicsParams::fixed().config(), &PhysicsConfig::fixed());
    }

    #[test]
    fn class_weights_up_weight_vulnerable_users() {
        let w = ClassWeights::default();
        assert!(w.weight("pedestrian") > w.weight("car"));
        assert!(w.weight("car") > w.weight("mailbox"));
        assert_eq!(w.weight("unheard-of"), w.default_weight);
        // Each class reads its own group's weight (by default the static and
        // the unknown weight are equal, so distinct values tell them apart).
        let w = ClassWeights { vulnerable: 0.8, vehicle: 0.7, static_object: 0.3, default_weight: 0.5 };
        for (class, weight) in
            [("cyclist", 0.8), ("construction_vehicle", 0.7), ("tree", 0.3), ("traffic_cone", 0.3), ("barrier", 0.3), ("sign", 0.5)]
        {
            assert_eq!(w.weight(class), weight, "{class}");
        }
    }

    #[test]
    fn invalid_physics_config_is_rejected_with_its_name() {
        let bad = PhysicsConfig { lane_half_width_m: f64::NAN, ..PhysicsConfig::default() };
        let err = bad.check().unwrap_err();
        assert!(err.to_string().contains("lane_half_width_m"));
        let bad = PhysicsConfig { brake_decel_mps2: 0.0, ..PhysicsConfig::default() };
        assert_eq!(bad.check().unwrap_err().to_string(), "brake_decel_mps2 must be a finite number > 0, got 0");
        // 0 is a hard corridor edge, so the rule these break is ">= 0".
        let bad = PhysicsConfig { soft_margin_m: -0.5, ..PhysicsConfig::default() };
        assert_eq!(bad.check().unwrap_err().to_string(), "soft_margin_m must be a finite number >= 0, got -0.5");
        let bad = PhysicsConfig { forecast_horizon_s: f64::NAN, ..PhysicsConfig::default() };
        assert_eq!(bad.check().unwrap_err().to_string(), "forecast_horizon_s must be a finite number >= 0, got NaN");
    }
}
