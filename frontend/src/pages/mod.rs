//! One folder per page.

pub mod audit;
pub mod workbench;
