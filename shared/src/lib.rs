//! `cadet-core` is the method of the CADET paper and nothing else: given a
//! frozen planner that can plan a scene under a batch of agent removals, it
//! computes per-agent influence, the physics prior rho, the cross-environment
//! stability sigma, the fused PCR score with its hard gate, the flag set, and
//! the test-time causal masking (TCM) plan; and it carries SpurGen, the
//! controlled benchmark whose ground truth is known by construction, with the
//! probes (CSI-rho / CSI-gt / CSI-ins, CRI, CCS) and every synthetic experiment
//! of the paper.
//!
//! Design choices that shape the whole crate:
//! - **Pure.** No IO, no clock, no OS randomness. Every random draw flows from
//!   an explicit seed through `rand_chacha`, and transcendental functions come
//!   from `libm`, so the native and the `wasm32-unknown-unknown` builds give
//!   bit-identical numbers.
//! - **One call per frame.** [`planner::Planner::plan_batch`] plans a scene
//!   under many removal masks at once (full scene, one row per ablated agent,
//!   then TCM/probe rows). A real ONNX head batches these rows in one forward
//!   pass; the mock planners share the per-agent work across rows.
//! - **Parameters are validated at construction** ([`audit::AuditParams`],
//!   [`physics::PhysicsParams`]): a value that exists is a valid value.

pub mod audit;
pub mod criteria;
pub mod experiments;
pub mod metrics;
pub mod openloop;
pub mod physics;
pub mod pipeline;
pub mod planner;
pub mod probe;
pub mod record;
pub mod scene;
pub mod spurgen;
pub mod stats;
pub mod tcm;

pub use audit::{AuditParams, ParamError};
pub use physics::PhysicsParams;
