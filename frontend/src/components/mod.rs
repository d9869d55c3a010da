//! What both pages show.

pub mod nav;
pub mod table;
