//! `cadet-server` is glue: the `cadet` command around `cadet-core` (the
//! method), `cadet-report` (tables and figures) and `cadet-api` (the
//! server's wire types). It reads frame files, runs ONNX planning heads
//! through ONNX Runtime, audits sets of frames, serves the audit API and
//! writes reports.
//!
//! `main.rs` only dispatches; the modules are public for the integration
//! tests and the benches.

mod atomic;
pub mod cli;
pub mod commands;
pub mod engine;
pub mod frames;
mod output;
pub mod runner;
pub mod server;
pub mod settings;
