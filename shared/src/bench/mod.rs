//! The controlled benchmark of the paper (Sec. V-A, VI-A..C, VI-G..H):
//! SpurGen scenes whose causal status is known by construction, the mock
//! planners with their injected shortcuts, the probes, and one function per
//! synthetic table and figure.
//!
//! | module | one idea |
//! |---|---|
//! | [`spurgen`] | the scene generator, its ground truth, noise and the probes' perturbations |
//! | [`mock_planner`] | the four mock planners and their two shortcuts |
//! | [`session`] | auditing a scene set, in one go or step by step |
//! | [`probe`] | CSI-rho, CSI-gt, CSI-ins, CRI and CCS of one module |
//! | [`experiments`] | every table and figure of one seed, and the report over seeds |
//! | [`report`] | the report's types: per seed, and over seeds as the JSON contract |
//! | [`paper`] | the paper's synthetic numbers (one data file) beside ours, differences marked |

pub mod experiments;
pub mod mock_planner;
pub mod paper;
pub mod probe;
pub mod report;
pub mod session;
pub mod spurgen;
