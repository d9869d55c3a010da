//! Open-loop planning metrics of the nuScenes literature (DESIGN.md section 5):
//! L2 to the logged ego trajectory and collision with the other agents'
//! future boxes, at 1 s, 2 s and 3 s, aggregated over time in both
//! conventions:
//! - **ST-P3** (also SparseDrive and VAD): the average over the steps up to t;
//! - **UniAD**: the value at time t.
//!
//! Everything else follows SparseDrive's released evaluation
//! (`planning_eval.py`), so the numbers compare with its tables:
//! - a frame enters only if its logged trajectory is valid at every step up
//!   to 3 s ("for incomplete gt, we do not count this sample"); a log or a
//!   plan that ends before 3 s is incomplete too;
//! - the ego box (4.084 m x 1.85 m) is shifted 0.5 m forward along its
//!   heading; the heading comes from central differences of the plan, and is
//!   straight for the whole plan when its last waypoint lies less than 0.5 m
//!   from its first; boxes intersect exactly (separating axes);
//! - a step where the logged ego trajectory itself collides counts as no
//!   collision, and stays in the denominator.
//!
//! Collision is SparseDrive's box test in both conventions: ST-P3, UniAD and
//! VAD rasterise occupancy instead, so only the temporal aggregation, not the
//! collision geometry, is theirs. A frame without future boxes enters the L2
//! but not the collision rates.

use serde::{Deserialize, Serialize};

use crate::geometry::GroundBox;
use crate::scene::EGO_BOX;
use crate::stats::ExactSum;

/// The ego box centre sits this far ahead of the plan point (the lidar).
pub const EGO_BOX_FORWARD_M: f64 = 0.5;
/// A plan whose last waypoint lies closer than this to its first keeps a
/// straight heading throughout.
pub const MIN_HEADING_MOTION_M: f64 = 0.5;
/// The longest horizon of the metrics; a frame needs a complete log up to it.
pub const HORIZON_S: f64 = 3.0;

/// Headings of a plan's waypoints, as SparseDrive's `get_yaw`: central
/// differences (the ego's current position, the origin, precedes the first
/// waypoint; the last waypoint uses a backward difference), or straight (0)
/// at every waypoint when the plan moves less than [`MIN_HEADING_MOTION_M`]
/// from its first waypoint to its last.
///
/// The angle is taken in SparseDrive's lidar frame (x right, y forward) and
/// turned into ours, so a waypoint whose neighbours coincide (a plan that
/// stops) gets `atan2(0, 0) = 0` there: a box turned to the ego's right, as
/// in the released evaluation.
pub fn plan_headings(plan: &[[f64; 2]]) -> Vec<f64> {
    let (Some(first), Some(last)) = (plan.first(), plan.last()) else { return Vec::new() };
    if libm::hypot(last[0] - first[0], last[1] - first[1]) < MIN_HEADING_MOTION_M {
        return vec![0.0; plan.len()];
    }
    let lidar = |p: [f64; 2]| [-p[1], p[0]];
    (0..plan.len())
        .map(|k| {
            let prev = if k == 0 { [0.0, 0.0] } else { lidar(plan[k - 1]) };
            let next = lidar(if k + 1 < plan.len() { plan[k + 1] } else { plan[k] });
            libm::atan2(next[1] - prev[1], next[0] - prev[0]) - core::f64::consts::FRAC_PI_2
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
    /// Other agents' boxes per step (invalid entries already removed);
    /// `None` when the frame has no future boxes.
    pub future_boxes: Option<Vec<Vec<GroundBox>>>,
    /// Seconds per step.
    pub timestep_s: f64,
}

/// Per-step errors of one plan against one frame's truth, over the steps up
/// to [`HORIZON_S`] that both the plan and the log have.
#[derive(Debug, Clone, PartialEq)]
pub struct StepErrors {
    /// L2 per step (None where the logged step is invalid).
    pub l2_m: Vec<Option<f64>>,
    /// Per step, whether the plan collides where the logged ego does not;
    /// `None` when the frame has no future boxes.
    pub collides: Option<Vec<bool>>,
}

pub fn step_errors(plan: &[[f64; 2]], truth: &OpenLoopTruth) -> StepErrors {
    // Up to 3 s only: SparseDrive cuts plan and log to its six steps before
    // it takes their headings, so a later waypoint never turns a box.
    let steps = plan.len().min(truth.gt_plan.len()).min(last_step(HORIZON_S, truth.timestep_s));
    let l2_m = (0..steps)
        .map(|k| {
            truth.gt_valid.get(k).copied().unwrap_or(false).then(|| {
                let (dx, dy) = (plan[k][0] - truth.gt_plan[k][0], plan[k][1] - truth.gt_plan[k][1]);
                libm::hypot(dx, dy)
            })
        })
        .collect();
    let collides = truth.future_boxes.as_ref().map(|future| {
        let plan_boxes = ego_boxes(&plan[..steps]);
        let gt_boxes = ego_boxes(&truth.gt_plan[..steps]);
        (0..steps)
            .map(|k| {
                let others = future.get(k).map_or(&[][..], Vec::as_slice);
                let hit = |ego: &GroundBox| others.iter().any(|b| ego.intersects(b));
                hit(&plan_boxes[k]) && !hit(&gt_boxes[k])
            })
            .collect()
    });
    StepErrors { l2_m, collides }
}

/// L2 (m) and collision rate (fraction) at 1 s, 2 s, 3 s and their average;
/// the collision rates are `null` when no frame has future boxes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct HorizonMetrics {
    pub l2_1s: f64,
    pub l2_2s: f64,
    pub l2_3s: f64,
    pub l2_avg: f64,
    pub col_1s: Option<f64>,
    pub col_2s: Option<f64>,
    pub col_3s: Option<f64>,
    pub col_avg: Option<f64>,
}

/// Both conventions.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct OpenLoopMetrics {
    pub stp3: HorizonMetrics,
    pub uniad: HorizonMetrics,
}

/// One frame's errors up to [`HORIZON_S`], when it enters the metrics: 1, 2
/// and 3 s are each a step (at 2 s a step, "1 s" would be read at 2 s), the
/// log is valid and the plan long enough up to 3 s. Otherwise it is left out.
#[derive(Debug, Clone, PartialEq)]
pub struct CompleteFrame {
    timestep_s: f64,
    l2_m: Vec<f64>,
    /// 1.0 at a step that collides; `None` without future boxes.
    collision: Option<Vec<f64>>,
}

impl CompleteFrame {
    /// `None` when the frame is incomplete (see the type).
    pub fn new(errors: &StepErrors, timestep_s: f64) -> Option<Self> {
        let per_second = 1.0 / timestep_s;
        if !(per_second >= 1.0 && (per_second - per_second.round()).abs() < 1e-6) {
            return None;
        }
        let l2_m: Vec<f64> = errors.l2_m.get(..last_step(HORIZON_S, timestep_s))?.iter().copied().collect::<Option<_>>()?;
        let collision = errors.collides.as_ref().map(|c| c[..l2_m.len()].iter().map(|&hit| f64::from(u8::from(hit))).collect());
        Some(Self { timestep_s, l2_m, collision })
    }

    /// Whether it enters the collision rates (it has future boxes).
    pub fn has_collision(&self) -> bool {
        self.collision.is_some()
    }
}

/// Accumulates per-frame step errors into the metrics over a set of frames.
/// Every value is over the same frames (the complete ones; for collision,
/// those of them with future boxes), as SparseDrive divides by its frame count.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OpenLoopAccumulator {
    // [convention][horizon] sums for l2 and collision, exact: the same
    // frames give the same metrics in any order.
    l2: [[ExactSum; 3]; 2],
    col: [[ExactSum; 3]; 2],
    frames: usize,
    collision_frames: usize,
}

/// The step (1-based) at which `horizon_s` ends.
fn last_step(horizon_s: f64, timestep_s: f64) -> usize {
    ((horizon_s / timestep_s).round() as usize).max(1)
}

impl OpenLoopAccumulator {
    pub fn add(&mut self, frame: &CompleteFrame) {
        self.frames += 1;
        self.collision_frames += usize::from(frame.has_collision());
        for (h, horizon_s) in [1.0, 2.0, 3.0].into_iter().enumerate() {
            let last = last_step(horizon_s, frame.timestep_s);
            self.l2[0][h].add(crate::stats::mean(&frame.l2_m[..last]));
            self.l2[1][h].add(frame.l2_m[last - 1]);
            if let Some(col) = &frame.collision {
                self.col[0][h].add(crate::stats::mean(&col[..last]));
                self.col[1][h].add(col[last - 1]);
            }
        }
    }

    /// Frames in the L2, and of them those in the collision rates.
    pub fn frames(&self) -> (usize, usize) {
        (self.frames, self.collision_frames)
    }

    /// `None` when no frame entered.
    pub fn metrics(&self) -> Option<OpenLoopMetrics> {
        if self.frames == 0 {
            return None;
        }
        let horizon = |conv: usize| {
            let [l1, l2, l3] = self.l2[conv].each_ref().map(|s| s.value() / self.frames as f64);
            let col = (self.collision_frames > 0).then(|| self.col[conv].each_ref().map(|s| s.value() / self.collision_frames as f64));
            HorizonMetrics {
                l2_1s: l1,
                l2_2s: l2,
                l2_3s: l3,
                l2_avg: (l1 + l2 + l3) / 3.0,
                col_1s: col.map(|c| c[0]),
                col_2s: col.map(|c| c[1]),
                col_3s: col.map(|c| c[2]),
                col_avg: col.map(|c| (c[0] + c[1] + c[2]) / 3.0),
            }
        };
        Some(OpenLoopMetrics { stp3: horizon(0), uniad: horizon(1) })
    }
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
        OpenLoopTruth { gt_valid: vec![true; gt.len()], gt_plan: gt, future_boxes: Some(boxes), timestep_s: 0.5 }
    }

    fn obstacle(x: f64, y: f64) -> GroundBox {
        GroundBox { x_m: x, y_m: y, length_m: 2.0, width_m: 2.0, yaw_rad: 0.0 }
    }

    fn metrics(frames: &[(Vec<[f64; 2]>, OpenLoopTruth)]) -> (OpenLoopMetrics, (usize, usize)) {
        let acc = accumulate(frames);
        (acc.metrics().unwrap(), acc.frames())
    }

    fn metrics_of(frames: &[(Vec<[f64; 2]>, OpenLoopTruth)]) -> Option<OpenLoopMetrics> {
        accumulate(frames).metrics()
    }

    fn accumulate(frames: &[(Vec<[f64; 2]>, OpenLoopTruth)]) -> OpenLoopAccumulator {
        let mut acc = OpenLoopAccumulator::default();
        for (plan, t) in frames {
            if let Some(frame) = CompleteFrame::new(&step_errors(plan, t), t.timestep_s) {
                acc.add(&frame);
            }
        }
        acc
    }

    #[test]
    fn l2_in_both_conventions() {
        // Plan 1 m/step too far each step: errors 1, 2, ..., 6 m... (per step k: k * 1 m).
        let (m, _) = metrics(&[(straight(6.0), truth(straight(5.0), vec![vec![]; 6]))]);
        // UniAD at t: steps 2, 4, 6 -> 2, 4, 6 m.
        assert_eq!((m.uniad.l2_1s, m.uniad.l2_2s, m.uniad.l2_3s), (2.0, 4.0, 6.0));
        // ST-P3 average up to t: mean(1,2)=1.5, mean(1..4)=2.5, mean(1..6)=3.5.
        assert_eq!((m.stp3.l2_1s, m.stp3.l2_2s, m.stp3.l2_3s), (1.5, 2.5, 3.5));
        assert!((m.stp3.l2_avg - 2.5).abs() < 1e-12);
        // Over two frames each value is the mean: beside a perfect plan, half.
        let (m, frames) =
            metrics(&[(straight(6.0), truth(straight(5.0), vec![vec![]; 6])), (straight(5.0), truth(straight(5.0), vec![vec![]; 6]))]);
        assert_eq!(frames, (2, 2));
        assert_eq!((m.uniad.l2_1s, m.uniad.l2_2s, m.uniad.l2_3s, m.uniad.l2_avg), (1.0, 2.0, 3.0, 2.0));
        // Lateral errors count like longitudinal ones: a plan 1 m left of a
        // log that is itself 1 m left is exact, one 1 m right of it is 2 m off.
        let left = |y: f64| straight(5.0).into_iter().map(|p| [p[0], y]).collect::<Vec<_>>();
        let (m, _) = metrics(&[(left(1.0), truth(left(1.0), vec![vec![]; 6]))]);
        assert_eq!(m.uniad.l2_3s, 0.0);
        let (m, _) = metrics(&[(left(-1.0), truth(left(1.0), vec![vec![]; 6]))]);
        assert_eq!(m.uniad.l2_3s, 2.0);
    }

    #[test]
    fn a_frame_with_an_incomplete_log_is_left_out_of_every_value() {
        // SparseDrive's planning_eval.py skips a frame unless every logged
        // step up to 3 s is valid. Frame a: errors k m at step k; frame b:
        // no error, its last two steps invalid. Kept, b would halve a's values.
        let a = (straight(6.0), truth(straight(5.0), vec![vec![]; 6]));
        let mut b = (straight(5.0), truth(straight(5.0), vec![vec![]; 6]));
        b.1.gt_valid[4] = false;
        b.1.gt_valid[5] = false;
        let (m, frames) = metrics(&[a.clone(), b]);
        assert_eq!(frames, (1, 1));
        assert_eq!((m.stp3.l2_1s, m.stp3.l2_2s, m.stp3.l2_3s), (1.5, 2.5, 3.5));
        assert_eq!(m.uniad.l2_3s, 6.0);
        // A log or a plan that ends before 3 s is incomplete too: no values at all.
        let short_log = (straight(6.0), truth(straight(5.0)[..4].to_vec(), vec![vec![]; 4]));
        let short_plan = (straight(6.0)[..4].to_vec(), truth(straight(5.0), vec![vec![]; 6]));
        for frame in [short_log, short_plan] {
            assert_eq!(CompleteFrame::new(&step_errors(&frame.0, &frame.1), 0.5), None);
            assert_eq!(metrics_of(&[frame]), None);
        }
        // At 0.25 s a step, 3 s is step 12: a 6-step log is incomplete.
        let mut quarter = a.1.clone();
        quarter.timestep_s = 0.25;
        assert_eq!(CompleteFrame::new(&step_errors(&a.0, &quarter), 0.25), None);
        // At 2 s or 0.4 s a step, 1 s is no step: left out, not read at 2 s or 1.2 s.
        for timestep_s in [2.0, 0.4] {
            assert_eq!(CompleteFrame::new(&step_errors(&a.0, &a.1), timestep_s), None);
        }
        assert!(CompleteFrame::new(&step_errors(&a.0, &a.1), 0.5).is_some());
    }

    #[test]
    fn a_frame_without_future_boxes_enters_the_l2_but_not_the_collision_rates() {
        let mut no_boxes = truth(straight(5.0), vec![]);
        no_boxes.future_boxes = None;
        let (m, frames) = metrics(&[(straight(6.0), no_boxes.clone())]);
        assert_eq!(frames, (1, 0));
        assert_eq!(m.uniad.l2_3s, 6.0);
        assert_eq!((m.uniad.col_1s, m.stp3.col_avg), (None, None));
        // Beside a frame that collides at its last step, it does not dilute the rate.
        let mut boxes = vec![vec![]; 6];
        boxes[5] = vec![obstacle(36.5, 0.0)];
        let (m, frames) = metrics(&[(straight(6.0), no_boxes), (straight(6.0), truth(straight(5.0), boxes))]);
        assert_eq!(frames, (2, 1));
        assert_eq!(m.uniad.col_3s, Some(1.0));
    }

    #[test]
    fn headings_follow_central_differences_and_stay_straight_for_a_plan_that_barely_moves() {
        let plan = [[1.0, 0.0], [2.0, 1.0], [3.0, 2.0]];
        let h = plan_headings(&plan);
        // Step 0: (2,1) - (0,0) -> atan2(1, 2); step 1: (3,2) - (1,0) -> 45 deg; last: backward (1,1).
        assert!((h[0] - libm::atan2(1.0, 2.0)).abs() < 1e-12);
        assert!((h[1] - core::f64::consts::FRAC_PI_4).abs() < 1e-12);
        assert!((h[2] - core::f64::consts::FRAC_PI_4).abs() < 1e-12);
        // First to last waypoint under 0.5 m: straight everywhere.
        let still = [[0.1, 0.1], [0.2, 0.2], [0.2, 0.2]];
        assert!(plan_headings(&still).iter().all(|&y| y == 0.0));
        // What counts is the motion from first to last waypoint, wherever the plan lies:
        // 0.4 m sideways, 5 m ahead, is straight; exactly 0.5 m is not "under" it.
        assert!(plan_headings(&[[5.0, 0.0], [5.0, 0.4]]).iter().all(|&y| y == 0.0));
        assert!(plan_headings(&[[0.0, 5.0], [0.4, 5.0]]).iter().all(|&y| y == 0.0));
        assert!(plan_headings(&[[0.0, 0.0], [0.0, MIN_HEADING_MOTION_M]]).iter().any(|&y| y != 0.0));
        // Creeping 0.2 m a step at 45 degrees moves 1 m in all: each step's
        // own difference is short, but the plan keeps its heading.
        let creep: Vec<[f64; 2]> = (1..=6).map(|k| [0.2 * f64::from(k) / 2f64.sqrt(); 2]).collect();
        assert!(plan_headings(&creep).iter().all(|&y| (y - core::f64::consts::FRAC_PI_4).abs() < 1e-9));
        assert!(plan_headings(&[]).is_empty());
    }

    #[test]
    fn a_plan_that_stops_turns_its_box_to_the_right_as_sparsedrive_does() {
        // 5 m, then stopped at the third waypoint: from the fourth on the
        // differences are (0, 0), and SparseDrive's atan2 points along the
        // lidar's x axis, the ego's right.
        let plan = [[2.0, 0.0], [4.0, 0.0], [5.0, 0.0], [5.0, 0.0], [5.0, 0.0], [5.0, 0.0]];
        let h = plan_headings(&plan);
        assert!(h[..3].iter().all(|y| y.abs() < 1e-12), "{h:?}");
        assert!(h[3..].iter().all(|y| (y + core::f64::consts::FRAC_PI_2).abs() < 1e-12), "{h:?}");
        // So a car alongside on the right is hit: the sideways box reaches
        // 2.042 m + 0.5 m to the right of the plan point.
        let beside = GroundBox { x_m: 5.0, y_m: -2.3 - 1.0, length_m: 4.0, width_m: 2.0, yaw_rad: 0.0 };
        let boxes = ego_boxes(&plan);
        assert!(boxes[5].intersects(&beside) && !boxes[0].intersects(&beside));
    }

    #[test]
    fn waypoints_past_3_s_do_not_turn_the_boxes_up_to_it() {
        // Eight steps; the plan swerves left at step 7 (3.5 s). Cut to six
        // steps first, as SparseDrive does, step 6 keeps its straight
        // heading and misses the box beside it; turned toward step 7 it
        // would reach it.
        let mut plan = straight(5.0);
        plan.extend([[35.0, 30.0], [35.0, 60.0]]);
        let mut gt = straight(5.0);
        gt.extend([[35.0, 0.0], [40.0, 0.0]]);
        let mut boxes = vec![vec![]; 8];
        boxes[5] = vec![GroundBox { x_m: 30.0, y_m: 2.3, length_m: 1.0, width_m: 1.0, yaw_rad: 0.0 }];
        let t = OpenLoopTruth { gt_valid: vec![true; 8], gt_plan: gt, future_boxes: Some(boxes), timestep_s: 0.5 };
        let e = step_errors(&plan, &t);
        assert_eq!(e.l2_m.len(), 6);
        assert_eq!(e.collides, Some(vec![false; 6]));
        // Invalid log steps past 3 s do not keep a frame out either.
        let mut padded = t.clone();
        padded.gt_valid[6] = false;
        padded.gt_valid[7] = false;
        assert!(CompleteFrame::new(&step_errors(&plan, &padded), 0.5).is_some());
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
    fn collision_rates_and_a_logged_collision_counted_as_none() {
        // Plan drives 6 m/step; an obstacle sits at x = 24 (step 4 only) and
        // another at x = 36 where the logged trajectory (5 m/step, at 30 m)
        // ... does not reach. The logged ego is stopped short of both.
        let plan = straight(6.0);
        let mut boxes = vec![vec![]; 6];
        boxes[3] = vec![obstacle(24.0 + 0.5, 0.0)];
        let gt: Vec<[f64; 2]> = (1..=6).map(|k| [2.0 * f64::from(k), 0.0]).collect();
        let e = step_errors(&plan, &truth(gt.clone(), boxes.clone()));
        assert_eq!(e.collides, Some(vec![false, false, false, true, false, false]));
        let (m, _) = metrics(&[(plan.clone(), truth(gt.clone(), boxes.clone()))]);
        assert_eq!((m.uniad.col_1s, m.uniad.col_2s, m.uniad.col_3s), (Some(0.0), Some(1.0), Some(0.0)));
        assert_eq!((m.stp3.col_1s, m.stp3.col_2s, m.stp3.col_3s), (Some(0.0), Some(0.25), Some(1.0 / 6.0)));
        // The average is over the three horizons.
        assert!((m.uniad.col_avg.unwrap() - 1.0 / 3.0).abs() < 1e-12);
        assert!((m.stp3.col_avg.unwrap() - (0.25 + 1.0 / 6.0) / 3.0).abs() < 1e-12);

        // If the logged ego itself sits in the obstacle at step 4, the step
        // is no collision but stays in the count (SparseDrive's
        // `box_coll & ~gt_box_coll` over every frame): beside the first
        // frame, the rate at 2 s is 1 of 2 frames, not 1 of 1.
        let mut gt_hit = gt.clone();
        gt_hit[3] = [24.0, 0.0];
        let e = step_errors(&plan, &truth(gt_hit.clone(), boxes.clone()));
        assert_eq!(e.collides, Some(vec![false; 6]));
        let (m, frames) = metrics(&[(plan.clone(), truth(gt, boxes.clone())), (plan, truth(gt_hit, boxes))]);
        assert_eq!(frames, (2, 2));
        assert_eq!(m.uniad.col_2s, Some(0.5));
    }
}
