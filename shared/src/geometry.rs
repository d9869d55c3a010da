//! Oriented boxes on the ground plane, in the ego frame (x forward, y left,
//! metres, yaw counter-clockwise from x): the one definition of a box's
//! corners, which the collision metric intersects and every drawing
//! (figures, the browser's views) outlines.

use serde::{Deserialize, Serialize};

/// The corners of the box centred at (x, y), `length` along `yaw` and
/// `width` across it: front-left, rear-left, rear-right, front-right.
/// Through `libm`, so native and wasm agree to the bit.
pub fn box_corners(x: f64, y: f64, length: f64, width: f64, yaw: f64) -> [(f64, f64); 4] {
    let (sin, cos) = (libm::sin(yaw), libm::cos(yaw));
    let (half_length, half_width) = (0.5 * length, 0.5 * width);
    [(half_length, half_width), (-half_length, half_width), (-half_length, -half_width), (half_length, -half_width)]
        .map(|(along, across)| (x + along * cos - across * sin, y + along * sin + across * cos))
}

/// An oriented box on the ground plane: centre, length along yaw, width.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GroundBox {
    pub x_m: f64,
    pub y_m: f64,
    pub length_m: f64,
    pub width_m: f64,
    pub yaw_rad: f64,
}

impl GroundBox {
    pub fn corners(&self) -> [(f64, f64); 4] {
        box_corners(self.x_m, self.y_m, self.length_m, self.width_m, self.yaw_rad)
    }

    /// Exact intersection of two oriented rectangles (separating axis
    /// theorem; touching counts as intersecting).
    pub fn intersects(&self, other: &GroundBox) -> bool {
        let (a, b) = (self.corners(), other.corners());
        let axes = [self.yaw_rad, self.yaw_rad + core::f64::consts::FRAC_PI_2, other.yaw_rad, other.yaw_rad + core::f64::consts::FRAC_PI_2];
        axes.iter().all(|&angle| {
            let axis = (libm::cos(angle), libm::sin(angle));
            let project = |pts: &[(f64, f64); 4]| {
                pts.iter()
                    .map(|p| p.0 * axis.0 + p.1 * axis.1)
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)))
            };
            let ((a_lo, a_hi), (b_lo, b_hi)) = (project(&a), project(&b));
            a_hi >= b_lo && b_hi >= a_lo
        })
    }
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn corners_of_an_axis_aligned_and_a_quarter_turned_box() {
        assert_eq!(box_corners(10.0, 2.0, 4.0, 2.0, 0.0), [(12.0, 3.0), (8.0, 3.0), (8.0, 1.0), (12.0, 1.0)]);
        let turned = box_corners(0.0, 0.0, 4.0, 2.0, core::f64::consts::FRAC_PI_2);
        // Length now runs along +y: the front-left corner is at (-1, 2).
        assert!((turned[0].0 + 1.0).abs() < 1e-12 && (turned[0].1 - 2.0).abs() < 1e-12, "{turned:?}");
    }

    #[test]
    fn rotated_boxes_intersect_exactly() {
        let a = GroundBox { x_m: 0.0, y_m: 0.0, length_m: 2.0, width_m: 2.0, yaw_rad: core::f64::consts::FRAC_PI_4 };
        // The rotated square reaches sqrt(2) along x; a box starting at 1.3 overlaps, at 1.5 it does not.
        assert!(a.intersects(&GroundBox { x_m: 1.3 + 0.5, y_m: 0.0, length_m: 1.0, width_m: 1.0, yaw_rad: 0.0 }));
        assert!(!a.intersects(&GroundBox { x_m: 1.5 + 0.5, y_m: 0.0, length_m: 1.0, width_m: 1.0, yaw_rad: 0.0 }));
    }
}
