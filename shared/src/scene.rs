//! The physical description of a frame that the audit reads: the ego's motion
//! and, per agent, what the perception stack reported (box, velocity,
//! confidence, class). Coordinates are the ego frame: x forward, y left,
//! metres; yaw counter-clockwise from x.

use serde::{Deserialize, Serialize};

/// The ego vehicle's footprint: SparseDrive's ego box, which the open-loop
/// collision metric (DESIGN.md section 5), the prior's time-to-collision and
/// every drawing of the ego use.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EgoBox {
    pub length_m: f64,
    pub width_m: f64,
}

/// SparseDrive's ego box: 4.084 m x 1.85 m.
pub const EGO_BOX: EgoBox = EgoBox { length_m: 4.084, width_m: 1.85 };

/// The ego vehicle's velocity in its own frame (m/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EgoState {
    pub vx_mps: f64,
    pub vy_mps: f64,
}

/// One detected agent as the perception stack reports it.
///
/// Velocities are absolute, expressed in the ego frame (the nuScenes
/// convention), so the ego's own motion is subtracted where relative motion
/// matters (TTC).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AgentState {
    pub x_m: f64,
    pub y_m: f64,
    pub length_m: f64,
    pub width_m: f64,
    pub yaw_rad: f64,
    pub vx_mps: f64,
    pub vy_mps: f64,
    /// Detection confidence in [0, 1].
    pub confidence: f64,
    /// The class weight omega of the physics prior, looked up from the class
    /// by the caller (see [`crate::method::physics::ClassWeights`]).
    pub class_weight: f64,
}

impl AgentState {
    /// Half extents of the oriented box projected on the ego axes
    /// (longitudinal, lateral), in metres.
    pub fn half_extents_m(&self) -> (f64, f64) {
        let (sin, cos) = (libm::sin(self.yaw_rad).abs(), libm::cos(self.yaw_rad).abs());
        let half_x = 0.5 * (self.length_m * cos + self.width_m * sin);
        let half_y = 0.5 * (self.length_m * sin + self.width_m * cos);
        (half_x, half_y)
    }

    /// Speed over ground in m/s.
    pub fn speed_mps(&self) -> f64 {
        libm::hypot(self.vx_mps, self.vy_mps)
    }
}

/// What the audit needs to know about a frame beyond the planner itself.
pub trait AuditScene {
    fn ego(&self) -> EgoState;
    fn agents(&self) -> &[AgentState];
    /// Index of the frame's environment in the audit set's environment list;
    /// frames are grouped by it for the stability term sigma.
    fn environment(&self) -> usize;
    /// A grouping key per agent (its class index) under which sigma and the
    /// invariance test pool agents across frames.
    fn agent_group(&self, index: usize) -> usize;
}
