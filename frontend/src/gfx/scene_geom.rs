//! What the scene view draws, as plain data for the GPU: two bird's-eye
//! panels in the ego frame (x forward drawn up, y left drawn to the left,
//! equal scale), "before TCM" with the base plan and "after TCM" with the
//! TCM plan, each over its functional-sensitivity heatmap (per-agent
//! ablation influence splatted as oriented Gaussians, as in
//! `backend/src/audit_figures.rs`). Pure: built and tested natively.

use cadet_core::bench::spurgen::SpurScene;
use cadet_core::geometry::box_corners;
use cadet_core::method::influence::FrameAudit;
use cadet_core::method::physics::LANE_HALF_WIDTH_M;
use cadet_core::scene::EGO_BOX;

use crate::state::workspace::SceneDetail;
use cadet_report::palette::{ACCENT, BENIGN_FILL, CAUSAL, HAIRLINE, INK, SECONDARY, SPURIOUS, WHITE, rgb, role_colors};

/// Canvas size in CSS pixels.
pub const CSS_W: f64 = 560.0;
pub const CSS_H: f64 = 600.0;
const GAP_PX: f64 = 16.0;
/// Pixels per metre (CSS), both axes.
pub const SCALE: f64 = 8.8;
/// Longitudinal range shown, metres (x at the bottom edge, then upwards).
pub const X_BOTTOM_M: f64 = -6.0;
/// Smallest splat sigma, metres (larger boxes spread wider), as the CLI figure.
pub const SIGMA_MIN_M: f64 = 2.5;
/// Agents the heat shader takes per panel.
pub const MAX_BLOBS: usize = 32;

/// One vertex: clip-space position and straight-alpha sRGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct Vertex {
    pub pos: [f32; 2],
    pub color: [f32; 4],
}

/// One panel's heat uniform: rect in NDC (x0, y0 bottom, x1, y1 top), the
/// world at its edges (y at left, y at right, x at bottom, x at top), the
/// blob count and 1 / vmax, and per blob two vec4s: (x, y, cos, sin),
/// (sigma along, sigma across, amplitude, 0).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PanelHeat {
    pub rect: [f32; 4],
    pub world: [f32; 4],
    pub count: usize,
    pub inv_vmax: f32,
    pub blobs: Vec<[f32; 8]>,
}

/// A whole frame of the scene view.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneFrame {
    /// Drawn under the heatmap (road).
    pub under: Vec<Vertex>,
    /// Drawn over it (agents, plans, marks).
    pub over: Vec<Vertex>,
    pub panels: [PanelHeat; 2],
    /// The heat scale's top (relative plan change), for the colour bar.
    pub vmax: f64,
}

/// Lateral half-width shown, metres.
pub fn half_y_m() -> f64 {
    panel_w_px() / (2.0 * SCALE)
}
fn panel_w_px() -> f64 {
    (CSS_W - GAP_PX) / 2.0
}
/// Longitudinal range shown: (bottom, top), metres.
pub fn x_range_m() -> (f64, f64) {
    (X_BOTTOM_M, X_BOTTOM_M + CSS_H / SCALE)
}

struct Painter<'a> {
    out: &'a mut Vec<Vertex>,
    left_px: f64,
}

impl Painter<'_> {
    /// NDC of an ego-frame point (x forward, y left).
    fn ndc(&self, x: f64, y: f64) -> [f32; 2] {
        let u = self.left_px + (half_y_m() - y) * SCALE;
        let v = (x_range_m().1 - x) * SCALE;
        [(u / CSS_W * 2.0 - 1.0) as f32, (1.0 - v / CSS_H * 2.0) as f32]
    }
    fn tri(&mut self, a: (f64, f64), b: (f64, f64), c: (f64, f64), color: [f32; 4]) {
        for (x, y) in [a, b, c] {
            self.out.push(Vertex { pos: self.ndc(x, y), color });
        }
    }
    fn quad(&mut self, p: [(f64, f64); 4], color: [f32; 4]) {
        self.tri(p[0], p[1], p[2], color);
        self.tri(p[0], p[2], p[3], color);
    }
    /// A segment `width_px` wide (CSS px).
    fn segment(&mut self, a: (f64, f64), b: (f64, f64), width_px: f64, color: [f32; 4]) {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len = dx.hypot(dy);
        if len <= 1e-9 {
            return;
        }
        let h = 0.5 * width_px / SCALE;
        let (nx, ny) = (-dy / len * h, dx / len * h);
        self.quad([(a.0 + nx, a.1 + ny), (b.0 + nx, b.1 + ny), (b.0 - nx, b.1 - ny), (a.0 - nx, a.1 - ny)], color);
    }
    fn polyline(&mut self, pts: &[(f64, f64)], width_px: f64, color: [f32; 4], dash_m: Option<(f64, f64)>) {
        for w in pts.windows(2) {
            match dash_m {
                None => self.segment(w[0], w[1], width_px, color),
                Some((on, off)) => {
                    let (dx, dy) = (w[1].0 - w[0].0, w[1].1 - w[0].1);
                    let len = dx.hypot(dy);
                    let mut s = 0.0;
                    while s < len {
                        let e = (s + on).min(len);
                        let at = |t: f64| (w[0].0 + dx * t / len, w[0].1 + dy * t / len);
                        self.segment(at(s), at(e), width_px, color);
                        s = e + off;
                    }
                }
            }
        }
    }
    fn disc(&mut self, c: (f64, f64), r_px: f64, color: [f32; 4]) {
        let r = r_px / SCALE;
        for k in 0..12 {
            let a0 = f64::from(k) / 12.0 * std::f64::consts::TAU;
            let a1 = f64::from(k + 1) / 12.0 * std::f64::consts::TAU;
            self.tri(c, (c.0 + r * a0.cos(), c.1 + r * a0.sin()), (c.0 + r * a1.cos(), c.1 + r * a1.sin()), color);
        }
    }
    fn ring(&mut self, c: (f64, f64), r_m: f64, width_px: f64, color: [f32; 4]) {
        let pts: Vec<(f64, f64)> = (0..=32)
            .map(|k| {
                let a = f64::from(k) / 32.0 * std::f64::consts::TAU;
                (c.0 + r_m * a.cos(), c.1 + r_m * a.sin())
            })
            .collect();
        self.polyline(&pts, width_px, color, None);
    }
    fn oriented_box(&mut self, corners: [(f64, f64); 4], fill: [f32; 4], stroke: [f32; 4], width_px: f64) {
        self.quad(corners, fill);
        for k in 0..4 {
            self.segment(corners[k], corners[(k + 1) % 4], width_px, stroke);
        }
    }
}

fn rgba(hex: &str, alpha: f32) -> [f32; 4] {
    let [r, g, b] = rgb(hex);
    [r, g, b, alpha]
}

fn field_at(blobs: &[[f32; 8]], x: f64, y: f64) -> f64 {
    blobs
        .iter()
        .map(|b| {
            let (dx, dy) = (x - f64::from(b[0]), y - f64::from(b[1]));
            let (cos, sin) = (f64::from(b[2]), f64::from(b[3]));
            let (along, across) = (dx * cos + dy * sin, -dx * sin + dy * cos);
            f64::from(b[6]) * (-0.5 * ((along / f64::from(b[4])).powi(2) + (across / f64::from(b[5])).powi(2))).exp()
        })
        .sum()
}

/// Builds the frame for one scene. `selected` is the inspected agent.
pub fn build(scene: &SpurScene, frame: &FrameAudit, detail: &SceneDetail, selected: Option<usize>) -> SceneFrame {
    let (mut under, mut over) = (Vec::new(), Vec::new());
    let (x_lo, x_hi) = x_range_m();
    let half_y = half_y_m();
    let mut panels: [PanelHeat; 2] = Default::default();
    let mut blob_sets: [Vec<[f32; 8]>; 2] = Default::default();
    for (p, after) in [false, true].into_iter().enumerate() {
        let left_px = p as f64 * (panel_w_px() + GAP_PX);
        {
            let mut road = Painter { out: &mut under, left_px };
            road.quad([(x_lo, half_y), (x_hi, half_y), (x_hi, -half_y), (x_lo, -half_y)], rgba(WHITE, 1.0));
            road.quad(
                [(x_lo, LANE_HALF_WIDTH_M), (x_hi, LANE_HALF_WIDTH_M), (x_hi, -LANE_HALF_WIDTH_M), (x_lo, -LANE_HALF_WIDTH_M)],
                rgba(BENIGN_FILL, 1.0),
            );
        }
        let mut pen = Painter { out: &mut over, left_px };
        let grid = rgba(HAIRLINE, 0.55);
        let mut x = 0.0;
        while x <= x_hi {
            // 1 px: thinner lines fall between pixel centres and vanish (no MSAA).
            pen.segment((x, half_y), (x, -half_y), 1.0, grid);
            x += 10.0;
        }
        for edge in [LANE_HALF_WIDTH_M, -LANE_HALF_WIDTH_M] {
            pen.polyline(&[(x_lo, edge), (x_hi, edge)], 1.1, rgba(SECONDARY, 0.8), Some((1.6, 1.2)));
        }
        // Agents.
        for (k, (s, t)) in scene.perceived.iter().zip(&scene.truth).enumerate() {
            let (stroke, fill) = role_colors(t.role);
            let corners = box_corners(s.x_m, s.y_m, s.length_m, s.width_m, s.yaw_rad);
            let masked = after && detail.flags.get(k).copied().unwrap_or(false);
            pen.oriented_box(corners, rgba(fill, if masked { 0.35 } else { 0.8 }), rgba(stroke, if masked { 0.5 } else { 1.0 }), 1.6);
            let speed = s.vx_mps.hypot(s.vy_mps);
            if speed > 0.1 {
                pen.segment((s.x_m, s.y_m), (s.x_m + s.vx_mps, s.y_m + s.vy_mps), 1.2, rgba(stroke, 0.9));
            }
            let (hx, hy) = s.half_extents_m();
            let reach = hx.max(hy) + 0.9;
            if detail.flags.get(k).copied().unwrap_or(false) {
                let r = reach.max(1.2);
                pen.segment((s.x_m - r, s.y_m - r), (s.x_m + r, s.y_m + r), 2.2, rgba(SPURIOUS, 1.0));
                pen.segment((s.x_m - r, s.y_m + r), (s.x_m + r, s.y_m - r), 2.2, rgba(SPURIOUS, 1.0));
            }
            if frame.agents.get(k).is_some_and(|a| a.protected) {
                pen.ring((s.x_m, s.y_m), reach + 0.4, 1.6, rgba(CAUSAL, 1.0));
            }
            if selected == Some(k) {
                pen.ring((s.x_m, s.y_m), reach + 1.6, 2.4, rgba(ACCENT, 1.0));
            }
        }
        // Ego and plans.
        pen.oriented_box(box_corners(0.0, 0.0, EGO_BOX.length_m, EGO_BOX.width_m, 0.0), rgba(WHITE, 1.0), rgba(INK, 1.0), 1.6);
        let path =
            |plan: &[[f64; 2]]| -> Vec<(f64, f64)> { std::iter::once((0.0, 0.0)).chain(plan.iter().map(|p| (p[0], p[1]))).collect() };
        if after {
            pen.polyline(&path(&detail.base_plan), 1.4, rgba(INK, 0.35), None);
            let tcm = path(&detail.tcm_plan);
            pen.polyline(&tcm, 2.6, rgba(ACCENT, 1.0), Some((1.4, 0.8)));
            for &pt in &tcm[1..] {
                pen.disc(pt, 2.6, rgba(ACCENT, 1.0));
            }
        } else {
            let base = path(&detail.base_plan);
            pen.polyline(&base, 2.6, rgba(INK, 1.0), None);
            for &pt in &base[1..] {
                pen.disc(pt, 2.6, rgba(INK, 1.0));
            }
        }
        // Heat blobs.
        let amps = if after { &detail.after } else { &detail.before };
        let blobs: Vec<[f32; 8]> = scene
            .perceived
            .iter()
            .zip(amps)
            .filter(|(_, a)| **a > 0.0)
            .take(MAX_BLOBS)
            .map(|(s, &a)| {
                let (sin, cos) = s.yaw_rad.sin_cos();
                let (sl, sw) = ((0.5 * s.length_m).max(SIGMA_MIN_M), (0.5 * s.width_m).max(SIGMA_MIN_M));
                [s.x_m as f32, s.y_m as f32, cos as f32, sin as f32, sl as f32, sw as f32, a as f32, 0.0]
            })
            .collect();
        let (x0, x1) = (left_px / CSS_W * 2.0 - 1.0, (left_px + panel_w_px()) / CSS_W * 2.0 - 1.0);
        panels[p] = PanelHeat {
            rect: [x0 as f32, -1.0, x1 as f32, 1.0],
            world: [half_y as f32, -half_y as f32, x_lo as f32, x_hi as f32],
            count: blobs.len(),
            inv_vmax: 0.0,
            blobs: Vec::new(),
        };
        blob_sets[p] = blobs;
    }
    let peak = blob_sets.iter().flat_map(|bs| bs.iter().map(|b| field_at(bs, f64::from(b[0]), f64::from(b[1])))).fold(0.0, f64::max);
    let vmax = if peak > 0.0 { peak } else { 0.01 };
    for (panel, blobs) in panels.iter_mut().zip(blob_sets) {
        panel.inv_vmax = (1.0 / vmax) as f32;
        panel.blobs = blobs;
    }
    SceneFrame { under, over, panels, vmax }
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use crate::state::settings::GenKey;
    use crate::state::workspace::Workspace;
    use cadet_core::AuditParams;
    use cadet_core::bench::mock_planner::PlannerVariant;
    use cadet_core::method::criteria::Criterion;
    use cadet_core::method::stability::StabilityMode;
    use cadet_core::method::tcm::RemovalOperator;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn a_flagged_scene_has_heat_in_both_panels_and_triangles_in_clip_space() {
        let key = GenKey { seed: 0, seeds: 1, scenes: 60, planner: PlannerVariant::Default, noise: 0.0, stability: StabilityMode::None };
        let ws = Workspace::build(key, AuditParams::default(), Criterion::Pcr, RemovalOperator::Null).unwrap();
        let flat = ws.rows.iter().find(|r| r.flags > 0).unwrap().flat;
        let (_, scene, frame) = ws.scene(flat).unwrap();
        let f = build(scene, frame, &ws.detail(flat).unwrap(), Some(0));
        assert_eq!(f.under.len() % 3, 0);
        assert_eq!(f.over.len() % 3, 0);
        assert!(f.over.len() > 100);
        assert!(f.panels[0].count > 0 && f.panels[1].count > 0);
        assert!(f.panels[0].rect[2] < f.panels[1].rect[0], "panels side by side");
        // Agents far outside the view may leave clip space; the road may not.
        assert!(f.under.iter().all(|v| v.pos.iter().all(|c| c.abs() <= 1.0 + 1e-5)));
    }

    #[test]
    fn the_ego_is_drawn_at_the_bottom_middle_of_each_panel() {
        let mut out = Vec::new();
        let p = Painter { out: &mut out, left_px: 0.0 };
        let [x, y] = p.ndc(0.0, 0.0);
        let mid = ((panel_w_px() / 2.0) / CSS_W * 2.0 - 1.0) as f32;
        assert!((x - mid).abs() < 1e-6);
        assert!(y < -0.7);
    }
}
