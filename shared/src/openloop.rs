//! Open-loop planning metrics of the nuScenes literature (DESIGN.md section 5):
//! L2 to the logged ego trajectory and collision with the other agents' logged
//! future boxes, at 1 s, 2 s and 3 s, in both conventions:
//! - **ST-P3** (also SparseDrive and VAD): the average over the horizon up to t;
//! - **UniAD**: the value at time t.
//!
//! Collision follows SparseDrive's released evaluation: the ego box
//! (4.084 m x 1.85 m) is shifted 0.5 m forward along its heading; the heading
//! comes from central differences of the plan and is kept straight where the
//! plan moves less than 0.5 m; boxes intersect exactly (separating axes on the
//! oriented rectangles); a step where the logged ego trajectory itself
//! collides is not counted.

use serde::{Deserialize, Serialize};

use crate::geometry::GroundBox;
use crate::scene::EGO_BOX;

/// The ego box centre sits this far ahead of the plan point (the lidar).
pub const EGO_BOX_FORWARD_M: f64 = 0.5;
/// Below this displacement the heading is kept straight.
pub const MIN_HEADING_MOTION_M: f64 = 0.5;

/// Headings of a plan's waypoints from central differences (the ego's
/// current position, the origin, precedes the first waypoint; the last
/// waypoint uses a backward difference); straight (0) where the difference
/// is shorter than [`MIN_HEADING_MOTION_M`].
pub fn plan_headings(plan: &[[f64; 2]]) -> Vec<f64> {
    (0..plan.len())
        .map(|k| {
            let prev = if k == 0 { [0.0, 0.0] } else { plan[k - 1] };
            let next = if k + 1 < plan.len() { plan[k + 1] } else { plan[k] };
            let (dx, dy) = (next[0] - prev[0], next[1] - prev[1]);
            if libm::hypot(dx, dy) < MIN_HEADING_MOTION_M { 0.0 } else { libm::atan2(dy, dx) }
        })
        .collect()
}

/// The ego box at every waypoint of a plan.
pub fn ego_boxes(plan: &[[f64; 2]]) -> Vec<GroundBox> {
    plan.iter()
        .zip(plan_headings(plan))
        .map(|(p, yaw)| GroundBox {
            x_m: p[0] + EGO_BOX_FORWARD_M * libm::cos(yaw),
            y_m: p[1] + EGO_BOX_FORWARD_M * libm::sin(yaw),
            length_m: EGO_BOX.length_m,
            width_m: EGO_BOX.width_m,
            yaw_rad: yaw,
        })
        .collect()
}

/// Ground truth of one frame for the open-loop metrics.
#[derive(Debug, Clone, PartialEq)]
pub struct OpenLoopTruth {
    /// Logged ego trajectory, cumulative waypoints.
    pub gt_plan: Vec<[f64; 2]>,
    /// Valid steps of `gt_plan`.
    pub gt_valid: Vec<bool>,
    /// Other agents' boxes per step (invalid entries already removed).
    pub future_boxes: Vec<Vec<GroundBox>>,
    /// Seconds per step.
    pub timestep_s: f64,
}

/// Per-step errors of one plan against one frame's truth.
#[derive(Debug, Clone, PartialEq)]
pub struct StepErrors {
    /// L2 per step (None where the logged step is invalid).
    pub l2_m: Vec<Option<f64>>,
    /// Collision per step (None where not counted: invalid step, or the
    /// logged ego itself collides there, or no future boxes).
    pub collides: Vec<Option<bool>>,
}

pub fn step_errors(plan: &[[f64; 2]], truth: &OpenLoopTruth) -> StepErrors {
    let steps = plan.len().min(truth.gt_plan.len());
    let l2_m = (0..steps)
        .map(|k| {
            truth.gt_valid.get(k).copied().unwrap_or(false).then(|| {
                let (dx, dy) = (plan[k][0] - truth.gt_plan[k][0], plan[k][1] - truth.gt_plan[k][1]);
                libm::hypot(dx, dy)
            })
        })
        .collect();
    let plan_boxes = ego_boxes(&plan[..steps]);
    let gt_boxes = ego_boxes(&truth.gt_plan[..steps]);
    let collides = (0..steps)
        .map(|k| {
            let valid = truth.gt_valid.get(k).copied().unwrap_or(false);
            let others = truth.future_boxes.get(k)?;
            if !valid || others.iter().any(|b| gt_boxes[k].intersects(b)) {
                return None;
            }
            Some(others.iter().any(|b| plan_boxes[k].intersects(b)))
        })
        .collect();
    StepErrors { l2_m, collides }
}

/// L2 (m) and collision rate (fraction) at 1 s, 2 s, 3 s and their average.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct HorizonMetrics {
    pub l2_1s: f64,
    pub l2_2s: f64,
    pub l2_3s: f64,
    pub l2_avg: f64,
    pub col_1s: f64,
    pub col_2s: f64,
    pub col_3s: f64,
    pub col_avg: f64,
}

/// Both conventions.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct OpenLoopMetrics {
    pub stp3: HorizonMetrics,
    pub uniad: HorizonMetrics,
}

/// Accumulates per-frame step errors into the metrics over a set of frames:
/// each (horizon, convention) value is the mean over frames that have it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OpenLoopAccumulator {
    // [convention][horizon] (sum, count) for l2 and collision.
    l2: [[(f64, usize); 3]; 2],
    col: [[(f64, usize); 3]; 2],
}

impl OpenLoopAccumulator {
    pub fn add(&mut self, errors: &StepErrors, timestep_s: f64) {
        for (h, horizon_s) in [1.0, 2.0, 3.0].into_iter().enumerate() {
            let last = ((horizon_s / timestep_s).round() as usize).max(1);
            if last > errors.l2_m.len() {
                continue;
            }
            let l2_upto: Vec<f64> = errors.l2_m[..last].iter().flatten().copied().collect();
            if !l2_upto.is_empty() {
                add_to(&mut self.l2[0][h], crate::stats::mean(&l2_upto));
            }
            if let Some(v) = errors.l2_m[last - 1] {
                add_to(&mut self.l2[1][h], v);
            }
            let col_upto: Vec<f64> = errors.collides[..last].iter().flatten().map(|&c| f64::from(u8::from(c))).collect();
            if !col_upto.is_empty() {
                add_to(&mut self.col[0][h], crate::stats::mean(&col_upto));
            }
            if let Some(c) = errors.collides[last - 1] {
                add_to(&mut self.col[1][h], f64::from(u8::from(c)));
            }
        }
    }

    pub fn metrics(&self) -> OpenLoopMetrics {
        let horizon = |conv: usize| {
            let m = |cells: &[[(f64, usize); 3]; 2], h: usize| {
                let (s, n) = cells[conv][h];
                if n == 0 { 0.0 } else { s / n as f64 }
            };
            let (l1, l2, l3) = (m(&self.l2, 0), m(&self.l2, 1), m(&self.l2, 2));
            let (c1, c2, c3) = (m(&self.col, 0), m(&self.col, 1), m(&self.col, 2));
            HorizonMetrics {
                l2_1s: l1,
                l2_2s: l2,
                l2_3s: l3,
                l2_avg: (l1 + l2 + l3) / 3.0,
                col_1s: c1,
                col_2s: c2,
                col_3s: c3,
                col_avg: (c1 + c2 + c3) / 3.0,
            }
        };
        OpenLoopMetrics { stp3: horizon(0), uniad: horizon(1) }
    }
}

fn add_to(cell: &mut (f64, usize), value: f64) {
    cell.0 += value;
    cell.1 += 1;
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    fn straight(step_m: f64) -> Vec<[f64; 2]> {
        (1..=6).map(|k| [step_m * f64::from(k), 0.0]).collect()
    }

    fn truth(gt: Vec<[f64; 2]>, boxes: Vec<Vec<GroundBox>>) -> OpenLoopTruth {
        OpenLoopTruth { gt_valid: vec![true; gt.len()], gt_plan: gt, future_boxes: boxes, timestep_s: 0.5 }
    }

    fn obstacle(x: f64, y: f64) -> GroundBox {
        GroundBox { x_m: x, y_m: y, length_m: 2.0, width_m: 2.0, yaw_rad: 0.0 }
    }

    #[test]
    fn l2_in_both_conventions() {
        // Plan 1 m/step too far each step: errors 1, 2, ..., 6 m... (per step k: k * 1 m).
        let plan = straight(6.0);
        let t = truth(straight(5.0), vec![vec![]; 6]);
        let mut acc = OpenLoopAccumulator::default();
        acc.add(&step_errors(&plan, &t), 0.5);
        let m = acc.metrics();
        // UniAD at t: steps 2, 4, 6 -> 2, 4, 6 m.
        assert_eq!((m.uniad.l2_1s, m.uniad.l2_2s, m.uniad.l2_3s), (2.0, 4.0, 6.0));
        // ST-P3 average up to t: mean(1,2)=1.5, mean(1..4)=2.5, mean(1..6)=3.5.
        assert_eq!((m.stp3.l2_1s, m.stp3.l2_2s, m.stp3.l2_3s), (1.5, 2.5, 3.5));
        assert!((m.stp3.l2_avg - 2.5).abs() < 1e-12);
    }

    #[test]
    fn headings_follow_central_differences_and_stay_straight_when_still() {
        let plan = [[1.0, 0.0], [2.0, 1.0], [3.0, 2.0]];
        let h = plan_headings(&plan);
        // Step 0: (2,1) - (0,0) -> atan2(1, 2); step 1: (3,2) - (1,0) -> 45 deg; last: backward (1,1).
        assert!((h[0] - libm::atan2(1.0, 2.0)).abs() < 1e-12);
        assert!((h[1] - core::f64::consts::FRAC_PI_4).abs() < 1e-12);
        assert!((h[2] - core::f64::consts::FRAC_PI_4).abs() < 1e-12);
        let still = [[0.1, 0.1], [0.2, 0.2], [0.2, 0.2]];
        assert!(plan_headings(&still).iter().all(|&y| y == 0.0));
    }

    #[test]
    fn ego_box_is_shifted_forward_along_the_heading() {
        let boxes = ego_boxes(&[[10.0, 0.0], [20.0, 0.0]]);
        assert!((boxes[0].x_m - 10.5).abs() < 1e-12 && boxes[0].y_m.abs() < 1e-12);
        // An obstacle whose near edge is 2.6 m ahead of the plan point: the
        // shifted box (front at 0.5 + 2.042 = 2.542 m) misses it, an
        // unshifted one would too; at 2.5 m the shift decides.
        let hit = obstacle(10.0 + 2.5 + 1.0, 0.0);
        assert!(boxes[0].intersects(&hit));
        let unshifted = GroundBox { x_m: 10.0, ..boxes[0] };
        assert!(!unshifted.intersects(&hit));
    }

    #[test]
    fn collision_rates_and_the_gt_collides_exclusion() {
        // Plan drives 6 m/step; an obstacle sits at x = 24 (step 4 only) and
        // another at x = 36 where the logged trajectory (5 m/step, at 30 m)
        // ... does not reach. The logged ego is stopped short of both.
        let plan = straight(6.0);
        let mut boxes = vec![vec![]; 6];
        boxes[3] = vec![obstacle(24.0 + 0.5, 0.0)];
        let gt: Vec<[f64; 2]> = (1..=6).map(|k| [2.0 * f64::from(k), 0.0]).collect();
        let t = truth(gt.clone(), boxes.clone());
        let e = step_errors(&plan, &t);
        assert_eq!(e.collides, vec![Some(false), Some(false), Some(false), Some(true), Some(false), Some(false)]);
        let mut acc = OpenLoopAccumulator::default();
        acc.add(&e, 0.5);
        let m = acc.metrics();
        assert_eq!((m.uniad.col_1s, m.uniad.col_2s, m.uniad.col_3s), (0.0, 1.0, 0.0));
        assert_eq!((m.stp3.col_1s, m.stp3.col_2s, m.stp3.col_3s), (0.0, 0.25, 1.0 / 6.0));

        // If the logged ego itself sits in the obstacle at step 4, that step is not counted.
        let mut gt_hit = gt;
        gt_hit[3] = [24.0, 0.0];
        let e = step_errors(&plan, &truth(gt_hit, boxes));
        assert_eq!(e.collides[3], None);
        let mut acc = OpenLoopAccumulator::default();
        acc.add(&e, 0.5);
        assert_eq!(acc.metrics().uniad.col_2s, 0.0, "no frame has step 4 counted");
    }
}
