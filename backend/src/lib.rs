//! `cadet-server` is glue: the `cadet` command's modules around `cadet-core`
//! (the method). It reads frame files, runs ONNX planning heads through
//! ONNX Runtime, and writes reports, tables and figures.

pub mod audit_cmd;
pub mod auditor;
pub mod bench;
pub mod cli;
pub mod engine;
pub mod frames;
pub mod frames_cmd;
pub mod output;
pub mod serve;
