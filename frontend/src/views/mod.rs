//! The page's views, one module each; `scene_geom` is the scene view's pure
//! geometry and `gpu` its wgpu renderer (wasm32 only).

pub mod audit_bev;
pub mod audit_history;
pub mod audit_page;
pub mod audit_summary;
pub mod controls;
#[cfg(target_arch = "wasm32")]
pub mod gpu;
pub mod inspector;
pub mod nav;
pub mod plane;
pub mod scene_geom;
pub mod scene_view;
pub mod scenes;
pub mod status;
pub mod tables;
