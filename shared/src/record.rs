//! The wire records of an audit run, shared by `cadet audit` (audit.jsonl,
//! summary.json), the server's event stream and the browser: one schema.
//! Keys are the fixed contract of DESIGN.md section 2; extra keys are
//! additions the contract allows.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::method::physics::Reach;
use crate::method::stability::StabilityMode;
use crate::method::tcm::RemovalOperator;
use crate::openloop::OpenLoopMetrics;

fn yes() -> bool {
    true
}

/// One agent of one audited frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(clippy::struct_excessive_bools, reason = "the audit.jsonl record of DESIGN.md section 2: each decision is its own key")]
pub struct AgentRecord {
    /// Position in the frame file's agent tensors.
    pub index: usize,
    pub class: String,
    /// Detection confidence.
    pub score: f64,
    pub path_relevance: f64,
    /// `null` when the agent is not closing.
    pub ttc_s: Option<f64>,
    pub urgency: f64,
    pub class_weight: f64,
    pub rho: f64,
    /// Plan change under ablation, metres (its JSON key, fixed by DESIGN.md
    /// section 2, is `influence_raw`).
    #[serde(rename = "influence_raw")]
    pub influence_raw_m: f64,
    /// Normalised per frame (`influence_raw_m / max`).
    pub influence: f64,
    /// Relative plan change `d(a, a_without_i)` (the paper's per-agent influence).
    pub influence_rel: f64,
    /// Relative plan change of ablating this agent on top of the PCR-TCM mask
    /// (`null` for the masked agents themselves).
    pub influence_rel_tcm: Option<f64>,
    pub sigma: f64,
    pub pcr: f64,
    pub flagged: bool,
    pub protected: bool,
    pub flagged_influence_only: bool,
    /// Ablated and scored (detection score at least the run's `min_score`);
    /// `false`: kept in the scene, influence, PCR and flags all zero.
    #[serde(default = "yes")]
    pub audited: bool,
    /// Audited, but its raw influence is below the run's `min_influence_m`:
    /// PCR 0, flagged by neither PCR nor influence-only.
    #[serde(default)]
    pub below_min_influence: bool,
    /// Ego-frame box for drawing: x, y, length, width, yaw.
    pub x_m: f64,
    pub y_m: f64,
    pub length_m: f64,
    pub width_m: f64,
    pub yaw_rad: f64,
}

/// One audited frame: a line of audit.jsonl and one `frame` event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameRecord {
    pub frame_id: String,
    pub environment: String,
    pub n_agents: usize,
    /// Agents below the run's minimum detection score: in the scene, not audited.
    #[serde(default)]
    pub n_skipped: usize,
    /// Metres, ego frame.
    pub plan_base: Vec<[f64; 2]>,
    pub plan_tcm: Vec<[f64; 2]>,
    pub plan_influence_tcm: Vec<[f64; 2]>,
    pub agents: Vec<AgentRecord>,
    /// CSI-rho distances of this frame for base / influence-TCM / PCR-TCM.
    pub csi_rho_distance: CsiRho,
    /// The logged trajectory, when the frame has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gt_plan: Option<Vec<[f64; 2]>>,
}

/// CSI-rho per variant (or, per frame, the distance `d` it averages).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CsiRho {
    pub base: f64,
    pub influence_tcm: f64,
    pub pcr_tcm: f64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct FlagsPerFrame {
    pub pcr: f64,
    pub influence_only: f64,
}

/// Open-loop metrics of the three variants.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct OpenLoopVariants {
    pub base: OpenLoopMetrics,
    pub influence_tcm: OpenLoopMetrics,
    pub pcr_tcm: OpenLoopMetrics,
}

/// The internal effect of TCM (paper Sec. VI-F): mean relative influence of
/// flagged, causal and spurious-region agents before and after masking.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Internal {
    /// `null` when nothing was flagged (a mean over no agent).
    pub flagged_before: Option<f64>,
    /// `null` when no agent is causal (`influence_causal`, under its DESIGN §2 key here).
    pub causal_before: Option<f64>,
    /// `null` when the internal-effect diagnostic was skipped.
    pub causal_after: Option<f64>,
    /// `null` when no agent was in the spurious region.
    pub spurious_region_before: Option<f64>,
    pub spurious_region_after: Option<f64>,
    pub n_flagged: usize,
    pub n_causal: usize,
    pub n_spurious_region: usize,
}

fn class_stability() -> StabilityMode {
    StabilityMode::Class
}

fn fixed_reach() -> Reach {
    Reach::Fixed
}

fn mask_removal() -> RemovalOperator {
    RemovalOperator::Null
}

/// The prototype dictionary of an audit with `prototype` removal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct DictionaryInfo {
    /// Prototypes in it ([`crate::method::tcm::PROTOTYPES`], fewer only for
    /// a set of fewer agents).
    pub prototypes: usize,
    /// Agent queries its k-means ran on: at most
    /// [`crate::method::tcm::DICTIONARY_QUERIES`] of `queries_offered`.
    pub queries: usize,
    /// The set's agent queries in all.
    pub queries_offered: usize,
}

/// A frame file an audit could not audit, and why.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct NotAudited {
    /// The file as the run was given it (a path; on the server, the uploaded name).
    pub file: String,
    pub reason: String,
}

/// summary.json and the `summary` event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub frames: usize,
    /// The frame files given that could not be audited, in input order,
    /// each with its reason (summary.md's "Frames not audited"): a run with
    /// any is not the audit of every file it was given. The page learns of
    /// each from the run's `error` event (`frame_failed`), so its build
    /// does not read this list: 5 KB of wasm its 3 MB budget lacks.
    #[serde(default)]
    #[cfg_attr(target_arch = "wasm32", serde(skip_deserializing))]
    pub frames_not_audited: Vec<NotAudited>,
    pub agents: usize,
    /// The minimum detection score of an audited agent.
    #[serde(default)]
    pub min_score: f64,
    /// Of `agents`, those below `min_score` (in the scene, not audited).
    #[serde(default)]
    pub agents_skipped: usize,
    /// How sigma was estimated (`none` or `class`); a summary from before
    /// the field existed used `class`.
    #[serde(default = "class_stability")]
    pub stability: StabilityMode,
    /// The minimum raw influence (m) of a scored agent; a summary from
    /// before the field existed had none (0).
    #[serde(default)]
    pub min_influence_m: f64,
    /// The physics prior's reach (`speed`, `fixed` or `closing`); a summary from before
    /// the field existed used the fixed reach (60 m, 4 s).
    #[serde(default = "fixed_reach")]
    pub reach: Reach,
    /// How TCM removed the flagged agents (and CSI-rho its deleted set):
    /// `mask`, `zero`, `mean` or `prototype`; the influence is measured by
    /// dropping each agent whatever this is. A summary from before the
    /// field existed used `mask`.
    #[serde(default = "mask_removal", with = "crate::method::tcm::by_audit_name")]
    pub removal: RemovalOperator,
    /// `prototype` removal's dictionary: what it was fitted on (absent for
    /// the other operators).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dictionary: Option<DictionaryInfo>,
    /// Sigma of each class the run scored (every audited agent of a class
    /// carries it): what an online audit of further frames scores with.
    #[serde(default)]
    pub sigma_by_class: BTreeMap<String, f64>,
    /// Mean relative influence of agents with rho >= rho_hi; `null` when
    /// there is none (`n_causal` 0).
    pub influence_causal: Option<f64>,
    /// Mean relative influence of agents with rho < rho_lo; `null` when
    /// there is none (`n_spurious` 0).
    pub influence_spurious: Option<f64>,
    pub influence_ratio: Option<f64>,
    /// Mean over frames of the largest relative influence of a spurious agent.
    pub max_spurious_influence_per_frame: f64,
    pub flags_per_frame: FlagsPerFrame,
    pub csi_rho: CsiRho,
    /// `null` when no frame has a complete logged trajectory up to 3 s.
    pub open_loop: Option<OpenLoopVariants>,
    /// Frames the open-loop L2 is over: a logged trajectory valid at every
    /// step up to 3 s, and a plan as long (SparseDrive's rule).
    #[serde(default)]
    pub open_loop_frames: usize,
    /// Of those, the frames with future boxes, which the collision rates are over.
    #[serde(default)]
    pub open_loop_collision_frames: usize,
    /// Frames with a logged trajectory that did not enter: a step invalid,
    /// or the log or the plan ending, before 3 s, or a timestep that does
    /// not divide 1 s.
    #[serde(default)]
    pub open_loop_frames_incomplete: usize,
    pub internal: Internal,
    /// Stages 1 and 2 (ablation, TCM, probes) per frame, milliseconds.
    pub audit_ms_per_frame: Option<f64>,
    pub plan_ms_single: Option<f64>,
    /// The internal-effect diagnostic per frame (`null` when skipped).
    #[serde(default)]
    pub internal_ms_per_frame: Option<f64>,
    #[serde(default)]
    pub n_causal: usize,
    #[serde(default)]
    pub n_spurious: usize,
}
