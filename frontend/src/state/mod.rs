//! The pure state of the pages (no browser API but the workbench page's
//! signals, so everything else is tested natively).

pub mod audit;
pub mod bench;
pub mod settings;
pub mod workbench;
pub mod workspace;
