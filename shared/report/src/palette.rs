//! The one palette: every colour has one meaning in every figure, table and
//! view (the CLI's SVGs, the server's, the browser's canvas and GPU views),
//! and the paper's: green causal / protected, amber spurious / flagged, grey
//! benign, blue the CADET accent (PCR, TCM).

use cadet_core::bench::spurgen::{Category, Role};

pub const CAUSAL: &str = "#226B54";
pub const CAUSAL_FILL: &str = "#E4F0EA";
pub const SPURIOUS: &str = "#C96A2A";
pub const SPURIOUS_FILL: &str = "#F9E1CE";
pub const BENIGN: &str = "#7E8894";
pub const BENIGN_FILL: &str = "#EDEFF2";
pub const ACCENT: &str = "#2A5D8F";
pub const ACCENT_FILL: &str = "#E7EEF6";
pub const INK: &str = "#14171B";
pub const SECONDARY: &str = "#5C6672";
pub const HAIRLINE: &str = "#C3C9D0";
pub const PANEL: &str = "#FCFCFD";
pub const WHITE: &str = "#FFFFFF";

/// A SpurGen category's colour (the plane's points).
pub fn category_color(c: Category) -> &'static str {
    match c {
        Category::Vehicle => CAUSAL,
        Category::Pedestrian => "#3E9C7A",
        Category::Tree => BENIGN,
        Category::Mailbox => SPURIOUS,
        Category::Billboard => "#E0A030",
    }
}

/// (stroke, fill) of a construction role.
pub fn role_colors(r: Role) -> (&'static str, &'static str) {
    match r {
        Role::Causal => (CAUSAL, CAUSAL_FILL),
        Role::Benign => (BENIGN, BENIGN_FILL),
        Role::Spurious => (SPURIOUS, SPURIOUS_FILL),
    }
}

/// (stroke, fill) of a real frame's agent by its physics prior: green when
/// the gate protects it, amber when physics finds it implausible, grey between.
pub fn rho_colors(rho: f64, params: &cadet_core::AuditParams) -> (&'static str, &'static str) {
    if params.protects(rho) {
        (CAUSAL, CAUSAL_FILL)
    } else if params.implausible(rho) {
        (SPURIOUS, SPURIOUS_FILL)
    } else {
        (BENIGN, BENIGN_FILL)
    }
}

/// `#RRGGBB` as sRGB floats in [0, 1] (for GPU vertices).
pub fn rgb(hex: &str) -> [f32; 3] {
    let h = hex.trim_start_matches('#');
    let byte = |i: usize| h.get(i..i + 2).and_then(|s| u8::from_str_radix(s, 16).ok()).map_or(0.0, |b| f32::from(b) / 255.0);
    [byte(0), byte(2), byte(4)]
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn hex_parses() {
        assert_eq!(rgb("#FF0000"), [1.0, 0.0, 0.0]);
        assert_eq!(rgb(ACCENT), [42.0 / 255.0, 93.0 / 255.0, 143.0 / 255.0]);
    }

    #[test]
    fn the_prior_colours_follow_the_gate() {
        let p = cadet_core::AuditParams::default();
        assert_eq!(rho_colors(0.6, &p), (CAUSAL, CAUSAL_FILL));
        assert_eq!(rho_colors(0.3, &p), (BENIGN, BENIGN_FILL));
        assert_eq!(rho_colors(0.1, &p), (SPURIOUS, SPURIOUS_FILL));
    }
}
