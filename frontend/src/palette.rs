//! The colours of the CLI figures (`backend/src/figures.rs`), so a role or a
//! category reads the same on the page, in the SVGs and in the paper.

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

pub fn category_color(c: Category) -> &'static str {
    match c {
        Category::Vehicle => "#226B54",
        Category::Pedestrian => "#3E9C7A",
        Category::Tree => "#7E8894",
        Category::Mailbox => "#C96A2A",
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

/// `#RRGGBB` as linear-free sRGB floats in [0, 1] (for the GPU vertices).
pub fn rgb(hex: &str) -> [f32; 3] {
    let h = hex.trim_start_matches('#');
    let byte = |i: usize| h.get(i..i + 2).and_then(|s| u8::from_str_radix(s, 16).ok()).map_or(0.0, |b| f32::from(b) / 255.0);
    [byte(0), byte(2), byte(4)]
}

#[cfg(test)]
mod tests {
    #[test]
    fn hex_parses() {
        assert_eq!(super::rgb("#FF0000"), [1.0, 0.0, 0.0]);
    }
}
