//! The page's views, one module each; `scene_geom` is the scene view's pure
//! geometry and `gpu` its wgpu renderer (wasm32 only).

pub mod controls;
#[cfg(target_arch = "wasm32")]
pub mod gpu;
pub mod inspector;
pub mod plane;
pub mod scene_geom;
pub mod scene_view;
pub mod scenes;
pub mod status;
pub mod tables;
