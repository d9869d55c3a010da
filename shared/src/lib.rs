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
//! - **Parameters are validated at construction** ([`params::AuditParams`],
//!   [`method::physics::PhysicsParams`]): a value that exists is a valid value.
//!
//! Layout: [`method`] is the paper's method (Sec. IV) for any planner;
//! [`bench`] is the controlled benchmark (SpurGen, the mock planners, the
//! probes, the experiments); around them the vocabulary both share: frames
//! ([`scene`], [`geometry`]), the planner interface ([`planner`]), the
//! parameters ([`params`]), plan distances and flag quality ([`metrics`]),
//! the open-loop metrics of real frames ([`openloop`]), the records an audit
//! run writes ([`record`]) and the statistics ([`stats`]).

pub mod bench;
pub mod geometry;
pub mod method;
pub mod metrics;
pub mod openloop;
pub mod params;
pub mod planner;
pub mod record;
pub mod scene;
pub mod stats;

pub use method::physics::PhysicsParams;
pub use params::{AuditParams, MinScore, ParamError, UnknownName};

// `wasm-pack test --headless --chrome`: the unit tests run in the browser.
#[cfg(all(test, target_arch = "wasm32"))]
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);
