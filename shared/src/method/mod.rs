//! The method of the paper (Sec. IV), planner-agnostic: it sees a planner
//! only through [`crate::planner::Planner`] and a frame only through
//! [`crate::scene::AuditScene`].
//!
//! | module | paper | one idea |
//! |---|---|---|
//! | [`influence`] | Eqs. 3-5 | ablation pass, raw and normalised influence, the frame audit |
//! | [`physics`] | Eq. 6 | the prior rho: corridor overlap, TTC urgency, class weight, confidence |
//! | [`stability`] | Sec. IV-A (c) | sigma, the dispersion of influence across environments |
//! | [`pcr`] | Eqs. 7-8 | the fused score, its hard gate, the flag rule and its boundary |
//! | [`criteria`] | Sec. V-A | PCR and the training-free baselines as flagging rules |
//! | [`tcm`] | Eq. 13 | removal operators, prototype dictionary, masked plans |
//! | [`correction`] | Sec. VI-C | how far TCM moves a plan; the largest-correction choice |
//! | [`pipeline`] | Alg. 1, Secs. V-B, VI-D..F | the two-stage audit of real frames and its summary |

pub mod correction;
pub mod criteria;
pub mod influence;
pub mod pcr;
pub mod physics;
pub mod pipeline;
pub mod stability;
pub mod tcm;
