//! The scene view's graphics: its geometry as plain data ([`scene_geom`],
//! tested natively) and the wgpu renderer that draws it ([`gpu`], wasm32).

#[cfg(target_arch = "wasm32")]
pub mod gpu;
pub mod scene_geom;
