//! Frame files (DESIGN.md section 4): one frame per `.safetensors` file with
//! the agents' boxes, velocities, classes and scores, the ego velocity, the
//! model's inputs, optional open-loop ground truth, and string metadata.
//!
//! Reading validates everything and reports *every* problem it finds, each
//! naming the tensor or key and what is wrong, so `cadet frames validate`
//! can list them all and `cadet audit` can refuse a frame with a clear error.

pub mod source;
pub mod synth;
pub mod write;

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

use cadet_core::geometry::GroundBox;
use cadet_core::method::physics::ClassWeights;
use cadet_core::method::pipeline::FrameInfo;
use cadet_core::openloop::OpenLoopTruth;
use cadet_core::scene::{AgentState, AuditScene, EgoState};
use safetensors::{Dtype, SafeTensors};

/// The tensors every frame must carry, and the optional ground truth.
const AGENT_BOXES: &str = "agent_boxes";
const AGENT_VELOCITY: &str = "agent_velocity";
const AGENT_CLASS: &str = "agent_class";
const AGENT_SCORE: &str = "agent_score";
const EGO_VELOCITY: &str = "ego_velocity";
const GT_PLAN: &str = "gt_plan";
const GT_PLAN_MASK: &str = "gt_plan_mask";
const GT_FUTURE_BOXES: &str = "gt_future_boxes";
const GT_FUTURE_MASK: &str = "gt_future_mask";
const DESCRIPTIVE: [&str; 9] =
    [AGENT_BOXES, AGENT_VELOCITY, AGENT_CLASS, AGENT_SCORE, EGO_VELOCITY, GT_PLAN, GT_PLAN_MASK, GT_FUTURE_BOXES, GT_FUTURE_MASK];

/// Whether `name` is one of the tensors the audit itself reads (boxes,
/// velocities, classes, scores, the ego velocity, the ground truth). A head
/// may take these as inputs too; the others exist only for the head.
pub fn is_descriptive(name: &str) -> bool {
    DESCRIPTIVE.contains(&name)
}

/// Size limits a frame must respect (the server tightens them).
#[derive(Debug, Clone, Copy)]
pub struct FrameLimits {
    pub max_agents: usize,
    pub max_file_bytes: u64,
}

/// The most agents in a frame outside the server (whose `--max-agents` sets its own).
pub const DEFAULT_MAX_AGENTS: usize = 4096;

impl Default for FrameLimits {
    fn default() -> Self {
        Self { max_agents: DEFAULT_MAX_AGENTS, max_file_bytes: 512 << 20 }
    }
}

/// One problem with a frame file.
#[derive(Debug, Clone, PartialEq)]
pub enum Problem {
    Unreadable(String),
    // The writer could not put the file in place (a missing folder, no
    // permission, a full disk).
    Unwritable(String),
    TooLarge {
        bytes: u64,
        limit: u64,
    },
    Malformed(String),
    Missing(&'static str),
    Dtype {
        tensor: String,
        expected: &'static str,
        got: String,
    },
    Shape {
        tensor: String,
        expected: String,
        got: Vec<usize>,
    },
    /// `element` counts in row-major order; `shape` places it.
    NonFinite {
        tensor: String,
        element: usize,
        shape: Vec<usize>,
    },
    NoAgents,
    TooManyAgents {
        n: usize,
        limit: usize,
    },
    ClassIndex {
        agent: usize,
        value: i64,
        classes: usize,
    },
    ScoreRange {
        agent: usize,
        value: f32,
    },
    // The corridor overlap and the collision check would read a box with no
    // size as a point or worse.
    BoxSize {
        agent: usize,
        length_m: f32,
        width_m: f32,
        height_m: f32,
    },
    // Ground truth beside nothing it belongs to (a mask without what it
    // masks) would be silently ignored.
    Orphan {
        tensor: &'static str,
        needs: &'static str,
    },
    MaskValue {
        tensor: &'static str,
        element: usize,
        value: u8,
    },
    Metadata {
        key: &'static str,
        problem: String,
    },
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Unreadable(e) => write!(f, "cannot read the file: {e}"),
            Self::Unwritable(e) => write!(f, "cannot write the file: {e}"),
            Self::TooLarge { bytes, limit } => write!(f, "file is {bytes} bytes, over the {limit}-byte limit"),
            Self::Malformed(e) => write!(f, "not a valid safetensors file: {e}"),
            Self::Missing(name) => write!(f, "tensor `{name}` is missing"),
            Self::Dtype { tensor, expected, got } => write!(f, "tensor `{tensor}` has dtype {got}, expected {expected}"),
            Self::Shape { tensor, expected, got } => write!(f, "tensor `{tensor}` has shape {got:?}, expected {expected}"),
            Self::NonFinite { tensor, element, shape } => {
                write!(f, "tensor `{tensor}` has a NaN or infinite value at element {element}")?;
                if shape.len() > 1 {
                    write!(f, " (index {:?} of shape {shape:?})", unravel(*element, shape))?;
                }
                Ok(())
            }
            Self::NoAgents => write!(f, "the frame has no agents (N = 0)"),
            Self::TooManyAgents { n, limit } => write!(
                f,
                "the frame has {n} agents, over the limit of {limit} (`cadet serve --max-agents`; {DEFAULT_MAX_AGENTS} elsewhere)"
            ),
            Self::ClassIndex { agent, value, classes } => {
                write!(f, "agent {agent} has class index {value}, outside the {classes} class_names (0..={})", classes.saturating_sub(1))
            }
            Self::ScoreRange { agent, value } => write!(f, "agent {agent} has score {value}, outside [0, 1]"),
            Self::BoxSize { agent, length_m, width_m, height_m } => {
                write!(f, "agent {agent} has a box of {length_m} x {width_m} x {height_m} m (length x width x height); each must be > 0")
            }
            Self::Orphan { tensor, needs } => write!(f, "tensor `{tensor}` is present without `{needs}`, which it belongs to"),
            Self::MaskValue { tensor, element, value } => {
                write!(f, "tensor `{tensor}` has value {value} at element {element}; a mask holds 0 or 1")
            }
            Self::Metadata { key, problem } => write!(f, "metadata `{key}`: {problem}"),
        }
    }
}

/// Every problem of one file.
#[derive(Debug, Clone)]
pub struct FrameError {
    pub path: PathBuf,
    pub problems: Vec<Problem>,
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: ", self.path.display())?;
        for (k, p) in self.problems.iter().enumerate() {
            if k > 0 {
                write!(f, "; ")?;
            }
            write!(f, "{p}")?;
        }
        Ok(())
    }
}

impl std::error::Error for FrameError {}

/// A tensor's values, typed.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    F32(Vec<f32>),
    I64(Vec<i64>),
    U8(Vec<u8>),
    Bool(Vec<bool>),
}

impl Values {
    pub(crate) fn dtype_name(&self) -> &'static str {
        match self {
            Self::F32(_) => "f32",
            Self::I64(_) => "i64",
            Self::U8(_) => "u8",
            Self::Bool(_) => "bool",
        }
    }
}

/// A named tensor of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    pub shape: Vec<usize>,
    pub values: Values,
}

/// What a frame file's bytes are, in short: their length and a hash of
/// them. Two files of equal `Contents` are compared byte for byte before one
/// is called a copy of the other ([`COPY_COUNTS_TWICE`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Contents {
    pub bytes: u64,
    pub digest: u64,
}

impl Contents {
    pub fn of(bytes: &[u8]) -> Self {
        use std::hash::{Hash, Hasher};
        // The std hasher with its fixed keys: the same digest in every run
        // (it is never stored or compared across builds).
        let mut hasher = std::hash::DefaultHasher::new();
        bytes.hash(&mut hasher);
        Self { bytes: bytes.len() as u64, digest: hasher.finish() }
    }
}

/// Why a second file with the bytes of an earlier one is not audited (the
/// CLI, Python) or is refused (the server).
pub const COPY_COUNTS_TWICE: &str = "a frame audited twice would count twice in sigma and the summary";

/// A validated frame.
#[derive(Debug, Clone)]
pub struct Frame {
    pub path: PathBuf,
    /// Its file's bytes, in short: the runner finds copies by them.
    pub contents: Contents,
    pub frame_id: String,
    pub environment: String,
    pub class_names: Vec<String>,
    pub timestep_s: f64,
    /// From metadata `plan_is_delta`, when present.
    pub plan_is_delta: Option<bool>,
    pub ego: EgoState,
    pub agents: Vec<AgentState>,
    pub class_index: Vec<usize>,
    /// Every tensor of the file, by name: a head takes the ones it declares,
    /// descriptive ones included (a head may read `agent_boxes`).
    pub inputs: BTreeMap<String, Tensor>,
    pub truth: Option<OpenLoopTruth>,
    pub metadata: HashMap<String, String>,
}

impl AuditScene for Frame {
    fn ego(&self) -> EgoState {
        self.ego
    }
    fn agents(&self) -> &[AgentState] {
        &self.agents
    }
    // A frame file alone knows no run: the runner numbers environments and
    // classes across the run after stage 1 (`runner::audit_frames`), so
    // stage 1 sees one group.
    fn environment(&self) -> usize {
        0
    }
    fn agent_group(&self, _index: usize) -> usize {
        0
    }
}

impl FrameInfo for Frame {
    fn frame_id(&self) -> &str {
        &self.frame_id
    }
    fn environment_name(&self) -> &str {
        &self.environment
    }
    fn class_name(&self, index: usize) -> &str {
        self.class_index.get(index).and_then(|&c| self.class_names.get(c)).map_or("unknown", String::as_str)
    }
    fn open_loop_truth(&self) -> Option<&OpenLoopTruth> {
        self.truth.as_ref()
    }
}

/// Reads and validates a frame file.
pub fn read_frame(path: &Path, limits: &FrameLimits) -> Result<Frame, FrameError> {
    source::read_frame_source(&source::FrameSource::at(path.to_path_buf()), limits)
        .map_err(|problems| FrameError { path: path.to_path_buf(), problems })
}

/// Validates frame bytes (the server's uploads go through here too).
pub(crate) fn parse_frame(bytes: &[u8], path: &Path, limits: &FrameLimits) -> Result<Frame, Vec<Problem>> {
    // One parse of the JSON header (it is most of the cost of a small frame);
    // it also checks that every tensor's offsets lie inside the file.
    let (header_len, header) = SafeTensors::read_metadata(bytes).map_err(|e| vec![Problem::Malformed(unreadable_layout(bytes, &e))])?;
    let data = bytes.get(HEADER_LEN_BYTES + header_len..).unwrap_or_default();
    let metadata: HashMap<String, String> = header.metadata().clone().unwrap_or_default();
    let mut problems = Vec::new();

    let mut tensors: BTreeMap<String, Tensor> = BTreeMap::new();
    // Tensors of a dtype no frame holds: named once, as such, not again as
    // missing where a check looks for them.
    let mut undecodable: std::collections::HashSet<String> = std::collections::HashSet::new();
    let boxes_dims: Option<Vec<usize>> = header.tensors().into_iter().find(|(name, _)| name == AGENT_BOXES).map(|(_, i)| i.shape.clone());
    for (name, info) in header.tensors() {
        let Some(raw) = data.get(info.data_offsets.0..info.data_offsets.1) else {
            problems.push(Problem::Malformed(format!("tensor `{name}` lies outside the file")));
            continue;
        };
        match decode(info.dtype, raw) {
            Ok(values) => {
                if let Values::F32(v) = &values
                    && let Some(element) = first_non_finite(v)
                {
                    problems.push(Problem::NonFinite { tensor: name.clone(), element, shape: info.shape.clone() });
                }
                tensors.insert(name, Tensor { shape: info.shape.clone(), values });
            }
            Err(got) => {
                problems.push(Problem::Dtype { expected: expected_dtype(&name), tensor: name.clone(), got });
                undecodable.insert(name);
            }
        }
    }

    // N from the boxes; every agent tensor must agree.
    let batched = tensors.get(AGENT_BOXES).is_some_and(|t| t.shape.len() == 3 && t.shape[0] == 1 && t.shape[2] == 7);
    let boxes_shape = if batched { "[N, 7] (a frame's agent tensors have no batch axis: drop the leading 1)" } else { "[N, 7]" };
    let boxes = f32_tensor(&tensors, &undecodable, AGENT_BOXES, &mut problems, |s| s.len() == 2 && s[1] == 7, boxes_shape);
    // N from the boxes' first axis, even when their second axis is wrong or
    // their dtype is (of [1, N, 7], the second), so the other agent tensors
    // are checked against the right N. Boxes of another rank give no N: the
    // other tensors are then not held to one (each would be named for it).
    let n_known = match boxes_dims.as_deref() {
        Some(&[1, n, 7] | &[n, _]) => Some(n),
        _ => None,
    };
    let n = n_known.unwrap_or(0);
    let rows_ok = |rows: usize| n_known.is_none_or(|n| n == rows);
    let n_text = n_known.map_or_else(|| String::from("N"), |n| n.to_string());
    if boxes.is_some() && n == 0 {
        problems.push(Problem::NoAgents);
    }
    if n > limits.max_agents {
        problems.push(Problem::TooManyAgents { n, limit: limits.max_agents });
    }
    let velocity = f32_tensor(
        &tensors,
        &undecodable,
        AGENT_VELOCITY,
        &mut problems,
        |s| s.len() == 2 && rows_ok(s[0]) && s[1] == 2,
        &format!("[{n_text}, 2]"),
    );
    let score = f32_tensor(&tensors, &undecodable, AGENT_SCORE, &mut problems, |s| s.len() == 1 && rows_ok(s[0]), &format!("[{n_text}]"));
    let ego = f32_tensor(&tensors, &undecodable, EGO_VELOCITY, &mut problems, |s| s == [2], "[2]");
    let class = match tensors.get(AGENT_CLASS) {
        None => {
            if !undecodable.contains(AGENT_CLASS) {
                problems.push(Problem::Missing(AGENT_CLASS));
            }
            None
        }
        Some(Tensor { shape, values: Values::I64(v) }) if shape.len() == 1 && rows_ok(shape[0]) => Some(v.clone()),
        Some(Tensor { shape, values: Values::I64(_) }) => {
            problems.push(Problem::Shape { tensor: AGENT_CLASS.into(), expected: format!("[{n_text}]"), got: shape.clone() });
            None
        }
        Some(t) => {
            problems.push(Problem::Dtype { tensor: AGENT_CLASS.into(), expected: "i64", got: t.values.dtype_name().into() });
            None
        }
    };

    let class_names: Vec<String> = match metadata.get("class_names") {
        None => {
            problems.push(Problem::Metadata { key: "class_names", problem: "missing (a JSON list of class names)".into() });
            Vec::new()
        }
        Some(text) => match serde_json::from_str::<Vec<String>>(text) {
            Ok(names) if names.is_empty() => {
                problems.push(Problem::Metadata { key: "class_names", problem: "is an empty list".into() });
                Vec::new()
            }
            // Classes are looked up by name (class weights, sigma per
            // class): an empty or repeated name would merge two classes.
            Ok(names) => {
                if let Some(k) = names.iter().position(String::is_empty) {
                    problems.push(Problem::Metadata { key: "class_names", problem: format!("entry {k} is an empty name") });
                }
                if let Some((k, name)) = names.iter().enumerate().find(|(k, name)| names[..*k].contains(name)) {
                    problems.push(Problem::Metadata { key: "class_names", problem: format!("entry {k} repeats the name {name:?}") });
                }
                names
            }
            Err(e) => {
                problems.push(Problem::Metadata { key: "class_names", problem: format!("not a JSON list of strings ({e})") });
                Vec::new()
            }
        },
    };
    let timestep_s = match metadata.get("timestep_s").map(|raw| (raw, raw.trim().parse::<f64>())) {
        None => 0.5,
        Some((_, Ok(t))) if t.is_finite() && t > 0.0 => t,
        Some((raw, _)) => {
            let shown: String = raw.chars().take(40).collect();
            problems.push(Problem::Metadata { key: "timestep_s", problem: format!("must be a positive number of seconds, got {shown:?}") });
            0.5
        }
    };
    // Read as the head's `cadet.plan_is_delta` is: case and spaces aside.
    let plan_is_delta = match metadata.get("plan_is_delta").map(|v| v.trim()) {
        None => None,
        Some(v) if v.eq_ignore_ascii_case("true") => Some(true),
        Some(v) if v.eq_ignore_ascii_case("false") => Some(false),
        Some(other) => {
            problems.push(Problem::Metadata { key: "plan_is_delta", problem: format!("must be true or false, got {other:?}") });
            None
        }
    };
    // Records and sigma's groups are keyed by these: an empty one is a
    // writer's slip, not a name (left out, each has its default).
    for (key, default) in [("frame_id", "the file's stem"), ("environment", "`unknown`")] {
        if metadata.get(key).is_some_and(|v| v.trim().is_empty()) {
            problems.push(Problem::Metadata { key, problem: format!("is empty (leave it out for {default})") });
        }
    }
    let frame_id = metadata
        .get("frame_id")
        .cloned()
        .unwrap_or_else(|| path.file_stem().map_or_else(String::new, |s| s.to_string_lossy().into_owned()));
    let environment = metadata.get("environment").cloned().unwrap_or_else(|| "unknown".into());

    let mut class_index = Vec::new();
    if let Some(classes) = &class {
        for (agent, &value) in classes.iter().enumerate() {
            if value < 0 || (value as usize) >= class_names.len() {
                if !class_names.is_empty() {
                    problems.push(Problem::ClassIndex { agent, value, classes: class_names.len() });
                }
                class_index.push(0);
            } else {
                class_index.push(value as usize);
            }
        }
    }
    if let Some((_, s)) = score {
        for (agent, &value) in s.iter().enumerate() {
            if !(0.0..=1.0).contains(&value) {
                problems.push(Problem::ScoreRange { agent, value });
            }
        }
    }
    // DESIGN section 3: a head input named `agent_*` is per-agent, [N, ...]
    // in the file; another N would only fail inside the engine.
    for (name, tensor) in &tensors {
        if name.starts_with("agent_") && !is_descriptive(name) && boxes.is_some() && tensor.shape.first() != Some(&n) {
            problems.push(Problem::Shape {
                tensor: name.clone(),
                expected: format!("[{n}, ...] (a per-agent input)"),
                got: tensor.shape.clone(),
            });
        }
    }
    if let Some((_, b)) = boxes {
        for (agent, dims) in b.chunks_exact(7).map(|b| &b[3..6]).enumerate().filter(|(_, d)| d.iter().any(|&x| x <= 0.0)) {
            problems.push(Problem::BoxSize { agent, length_m: dims[0], width_m: dims[1], height_m: dims[2] });
        }
    }
    let truth = open_loop_truth(&tensors, timestep_s, &mut problems);
    if !problems.is_empty() {
        return Err(problems);
    }
    let (Some((_, boxes)), Some((_, velocity)), Some((_, score)), Some((_, ego))) = (boxes, velocity, score, ego) else {
        return Err(vec![Problem::Malformed("required tensors missing".into())]);
    };
    let weights = ClassWeights::default();
    let agents = (0..n)
        .map(|i| {
            let b = &boxes[i * 7..i * 7 + 7];
            AgentState {
                x_m: f64::from(b[0]),
                y_m: f64::from(b[1]),
                length_m: f64::from(b[3]),
                width_m: f64::from(b[4]),
                yaw_rad: f64::from(b[6]),
                vx_mps: f64::from(velocity[2 * i]),
                vy_mps: f64::from(velocity[2 * i + 1]),
                confidence: f64::from(score[i]),
                class_weight: weights.weight(&class_names[class_index[i]]),
            }
        })
        .collect();
    let ego = EgoState { vx_mps: f64::from(ego[0]), vy_mps: f64::from(ego[1]) };
    Ok(Frame {
        path: path.to_path_buf(),
        contents: Contents::of(bytes),
        frame_id,
        environment,
        class_names,
        timestep_s,
        plan_is_delta,
        ego,
        agents,
        class_index,
        inputs: tensors,
        truth,
        metadata,
    })
}

/// The index of the first NaN or infinity. Blocks are checked without an
/// early exit, which vectorises; only a block with a bad value is searched.
/// The row-major index of element `flat` of a tensor of `shape`.
fn unravel(mut flat: usize, shape: &[usize]) -> Vec<usize> {
    let mut index = vec![0; shape.len()];
    for (slot, &dim) in index.iter_mut().zip(shape).rev() {
        if dim > 0 {
            *slot = flat % dim;
            flat /= dim;
        }
    }
    index
}

fn first_non_finite(values: &[f32]) -> Option<usize> {
    const BLOCK: usize = 64;
    let (k, block) = values.chunks(BLOCK).enumerate().find(|(_, b)| b.iter().fold(false, |bad, x| bad | !x.is_finite()))?;
    block.iter().position(|x| !x.is_finite()).map(|i| k * BLOCK + i)
}

/// The little-endian `u64` header length that opens a safetensors file.
const HEADER_LEN_BYTES: usize = 8;

/// Why safetensors refused `bytes`, with the sizes that say what happened
/// to the file: safetensors' own words are one phrase ("incomplete
/// metadata, file not fully covered") for a file cut short and for one
/// with bytes after its data.
fn unreadable_layout(bytes: &[u8], refusal: &safetensors::SafeTensorError) -> String {
    let file_len = bytes.len();
    let Some(header_len) = bytes.get(..HEADER_LEN_BYTES).map(|b| u64::from_le_bytes(b.try_into().unwrap_or_default())) else {
        return format!("the file is {file_len} bytes, shorter than the {HEADER_LEN_BYTES}-byte header length it starts with (cut short)");
    };
    let after_length = (file_len - HEADER_LEN_BYTES) as u64;
    if header_len > after_length {
        return format!(
            "the header is said to be {header_len} bytes, and only {after_length} follow (cut short, or not a safetensors file)"
        );
    }
    let header_end = HEADER_LEN_BYTES + header_len as usize;
    // The data the header's tensors claim: its end is the largest offset.
    let claimed =
        serde_json::from_slice::<serde_json::Map<String, serde_json::Value>>(&bytes[HEADER_LEN_BYTES..header_end]).ok().map(|h| {
            h.iter()
                .filter(|(name, _)| name.as_str() != "__metadata__")
                .filter_map(|(_, info)| info.get("data_offsets")?.get(1)?.as_u64())
                .max()
                .unwrap_or(0)
        });
    let data_len = (file_len - header_end) as u64;
    match claimed {
        Some(needed) if needed > data_len => {
            format!("its tensors' data needs {needed} bytes after the header, and the file has {data_len} (cut short)")
        }
        Some(needed) if needed < data_len => format!(
            "{} bytes follow the end of its tensors' data ({needed} bytes after the header, the file has {data_len}): bytes were added after it",
            data_len - needed
        ),
        _ => refusal.to_string(),
    }
}

fn decode(dtype: Dtype, data: &[u8]) -> Result<Values, String> {
    Ok(match dtype {
        // Extended rather than collected: `extend` over chunks of known count
        // compiles to a plain copy loop (no zero fill first), where `collect`
        // pushes one element at a time.
        Dtype::F32 => {
            let mut values = Vec::with_capacity(data.len() / 4);
            values.extend(data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])));
            Values::F32(values)
        }
        Dtype::I64 => {
            let mut values = Vec::with_capacity(data.len() / 8);
            values.extend(data.chunks_exact(8).map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])));
            Values::I64(values)
        }
        Dtype::U8 => Values::U8(data.to_vec()),
        Dtype::BOOL => Values::Bool(data.iter().map(|&b| b != 0).collect()),
        // safetensors' names (I32, F64) as the rest of the messages write them.
        other => return Err(format!("{other:?}").to_lowercase()),
    })
}

/// The dtype a tensor of this name must have (any the frame reader
/// decodes, for the head's own inputs).
fn expected_dtype(name: &str) -> &'static str {
    match name {
        AGENT_BOXES | AGENT_VELOCITY | AGENT_SCORE | EGO_VELOCITY | GT_PLAN | GT_FUTURE_BOXES => "f32",
        AGENT_CLASS => "i64",
        GT_PLAN_MASK | GT_FUTURE_MASK => "u8 or bool",
        _ => "f32, i64, u8 or bool",
    }
}

fn f32_tensor<'a>(
    tensors: &'a BTreeMap<String, Tensor>,
    undecodable: &std::collections::HashSet<String>,
    name: &'static str,
    problems: &mut Vec<Problem>,
    shape_ok: impl Fn(&[usize]) -> bool,
    expected: &str,
) -> Option<(&'a [usize], &'a [f32])> {
    match tensors.get(name) {
        None => {
            if !undecodable.contains(name) {
                problems.push(Problem::Missing(name));
            }
            None
        }
        Some(Tensor { shape, values: Values::F32(v) }) => {
            if shape_ok(shape) {
                Some((shape.as_slice(), v.as_slice()))
            } else {
                problems.push(Problem::Shape { tensor: name.into(), expected: expected.into(), got: shape.clone() });
                None
            }
        }
        Some(t) => {
            problems.push(Problem::Dtype { tensor: name.into(), expected: "f32", got: t.values.dtype_name().into() });
            None
        }
    }
}

fn open_loop_truth(tensors: &BTreeMap<String, Tensor>, timestep_s: f64, problems: &mut Vec<Problem>) -> Option<OpenLoopTruth> {
    for (tensor, needs) in [(GT_PLAN_MASK, GT_PLAN), (GT_FUTURE_BOXES, GT_PLAN), (GT_FUTURE_MASK, GT_FUTURE_BOXES)] {
        if tensors.contains_key(tensor) && !tensors.contains_key(needs) {
            problems.push(Problem::Orphan { tensor, needs });
        }
    }
    let plan = tensors.get(GT_PLAN)?;
    let Values::F32(points) = &plan.values else {
        problems.push(Problem::Dtype { tensor: GT_PLAN.into(), expected: "f32", got: plan.values.dtype_name().into() });
        return None;
    };
    if plan.shape.len() != 2 || plan.shape[1] != 2 {
        problems.push(Problem::Shape { tensor: GT_PLAN.into(), expected: "[T, 2]".into(), got: plan.shape.clone() });
        return None;
    }
    let t = plan.shape[0];
    let gt_plan: Vec<[f64; 2]> = points.chunks_exact(2).map(|c| [f64::from(c[0]), f64::from(c[1])]).collect();
    let u8_mask = |name: &'static str, expected: &[usize], problems: &mut Vec<Problem>| -> Option<Vec<bool>> {
        let tensor = tensors.get(name)?;
        match &tensor.values {
            Values::U8(v) if tensor.shape == expected => {
                if let Some((element, &value)) = v.iter().enumerate().find(|(_, b)| **b > 1) {
                    problems.push(Problem::MaskValue { tensor: name, element, value });
                }
                Some(v.iter().map(|&b| b != 0).collect())
            }
            Values::Bool(v) if tensor.shape == expected => Some(v.clone()),
            Values::U8(_) | Values::Bool(_) => {
                problems.push(Problem::Shape { tensor: name.into(), expected: format!("{expected:?}"), got: tensor.shape.clone() });
                None
            }
            other => {
                problems.push(Problem::Dtype { tensor: name.into(), expected: "u8", got: other.dtype_name().into() });
                None
            }
        }
    };
    let gt_valid = u8_mask(GT_PLAN_MASK, &[t], problems).unwrap_or_else(|| vec![true; t]);
    // Without the tensor the frame's collisions are unknown, not none: it
    // enters the L2 only.
    let mut future_boxes = None;
    if let Some(fb) = tensors.get(GT_FUTURE_BOXES) {
        match &fb.values {
            Values::F32(v) if fb.shape.len() == 3 && fb.shape[0] == t && fb.shape[2] == 7 => {
                let k = fb.shape[1];
                let mask = u8_mask(GT_FUTURE_MASK, &[t, k], problems).unwrap_or_else(|| vec![true; t * k]);
                let mut per_step = vec![Vec::new(); t];
                for (step, boxes) in per_step.iter_mut().enumerate() {
                    for j in 0..k {
                        if mask[step * k + j] {
                            let b = &v[(step * k + j) * 7..(step * k + j) * 7 + 7];
                            boxes.push(GroundBox {
                                x_m: f64::from(b[0]),
                                y_m: f64::from(b[1]),
                                length_m: f64::from(b[3]),
                                width_m: f64::from(b[4]),
                                yaw_rad: f64::from(b[6]),
                            });
                        }
                    }
                }
                future_boxes = Some(per_step);
            }
            Values::F32(_) => {
                problems.push(Problem::Shape { tensor: GT_FUTURE_BOXES.into(), expected: format!("[{t}, K, 7]"), got: fb.shape.clone() });
            }
            other => {
                problems.push(Problem::Dtype { tensor: GT_FUTURE_BOXES.into(), expected: "f32", got: other.dtype_name().into() });
            }
        }
    }
    Some(OpenLoopTruth { gt_plan, gt_valid, future_boxes, timestep_s })
}

/// Lists the frame files of the given paths: files as given, directories
/// expanded to their `*.safetensors` files in name order (not recursive).
/// A file named twice (or named and inside a named folder) is listed once,
/// where it first comes: audited twice it would count twice in the summary.
pub(crate) fn list_frames(paths: &[PathBuf]) -> std::io::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut seen = std::collections::HashSet::new();
    let mut push = |out: &mut Vec<PathBuf>, f: PathBuf| {
        // A file that cannot be resolved is kept as given: the reader names its problem.
        if seen.insert(std::fs::canonicalize(&f).unwrap_or_else(|_| f.clone())) {
            out.push(f);
        }
    };
    for p in paths {
        if p.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(p)?
                .filter_map(Result::ok)
                .map(|e| e.path())
                // Not only regular files: a pipe or a broken link named
                // *.safetensors is listed, and the reader says what it is.
                .filter(|f| !f.is_dir() && f.extension().is_some_and(|x| x == "safetensors"))
                .collect();
            files.sort();
            for f in files {
                push(&mut out, f);
            }
        } else {
            push(&mut out, p.clone());
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use safetensors::tensor::TensorView;

    #[test]
    fn a_non_finite_value_is_placed_by_its_index_and_a_bad_timestep_is_quoted() {
        assert_eq!(unravel(9, &[3, 7]), [1, 2]);
        assert_eq!(unravel(0, &[3, 7]), [0, 0]);
        assert_eq!(unravel(23, &[2, 3, 4]), [1, 2, 3]);
        let at = |shape: Vec<usize>| Problem::NonFinite { tensor: "agent_boxes".into(), element: 9, shape }.to_string();
        assert_eq!(at(vec![3, 7]), "tensor `agent_boxes` has a NaN or infinite value at element 9 (index [1, 2] of shape [3, 7])");
        assert_eq!(at(vec![12]), "tensor `agent_boxes` has a NaN or infinite value at element 9");
        let bytes = file_with(&[("agent_boxes", Dtype::F32, vec![2, 7]), ("agent_scores", Dtype::F32, vec![2])], &[("timestep_s", "soon")]);
        let err = parse_frame(&bytes, Path::new("f.safetensors"), &FrameLimits::default()).unwrap_err();
        assert!(err.iter().any(|p| p.to_string().contains("must be a positive number of seconds, got \"soon\"")), "{err:?}");
    }

    #[test]
    fn a_file_cut_short_is_told_from_one_with_bytes_added() {
        let whole = file_of(&[("agent_boxes", Dtype::F32, vec![2, 7]), ("agent_score", Dtype::F32, vec![2])]);
        let header_len = u64::from_le_bytes(whole[..8].try_into().unwrap());
        let data_len = whole.len() as u64 - 8 - header_len;
        let said = |bytes: &[u8]| match parse_frame(bytes, Path::new("f.safetensors"), &FrameLimits::default()).unwrap_err().as_slice() {
            [Problem::Malformed(why)] => why.clone(),
            other => panic!("{other:?}"),
        };
        assert_eq!(
            said(&whole[..whole.len() - 1]),
            format!("its tensors' data needs {data_len} bytes after the header, and the file has {} (cut short)", data_len - 1)
        );
        let added = [whole.as_slice(), b"garbage!"].concat();
        assert_eq!(
            said(&added),
            format!(
                "8 bytes follow the end of its tensors' data ({data_len} bytes after the header, the file has {}): bytes were added after it",
                data_len + 8
            )
        );
        assert_eq!(
            said(&whole[..20]),
            format!("the header is said to be {header_len} bytes, and only 12 follow (cut short, or not a safetensors file)")
        );
        assert_eq!(said(&whole[..5]), "the file is 5 bytes, shorter than the 8-byte header length it starts with (cut short)");
    }

    /// A frame file of `f32`/`i32` tensors (name, dtype, shape) with the
    /// contract's metadata, for the reader to judge.
    fn file_of(tensors: &[(&str, Dtype, Vec<usize>)]) -> Vec<u8> {
        file_with(tensors, &[])
    }

    /// [`file_of`] with more metadata.
    fn file_with(tensors: &[(&str, Dtype, Vec<usize>)], extra: &[(&str, &str)]) -> Vec<u8> {
        // f32 elements of bytes 0x3f are 0.747: a valid box size and score;
        // other dtypes are zeros (class index 0).
        let data: Vec<Vec<u8>> = tensors
            .iter()
            .map(|(_, dtype, shape)| {
                vec![if *dtype == Dtype::F32 { 0x3f } else { 0 }; shape.iter().product::<usize>() * dtype.bitsize() / 8]
            })
            .collect();
        let views: Vec<(&str, TensorView<'_>)> = tensors
            .iter()
            .zip(&data)
            .map(|((name, dtype, shape), d)| (*name, TensorView::new(*dtype, shape.clone(), d).unwrap()))
            .collect();
        let mut metadata = HashMap::from([("class_names".to_string(), "[\"car\"]".to_string())]);
        metadata.extend(extra.iter().map(|(k, v)| (k.to_string(), v.to_string())));
        safetensors::serialize(views, Some(metadata)).unwrap()
    }

    fn problems_of(bytes: &[u8]) -> Vec<String> {
        parse_frame(bytes, Path::new("f.safetensors"), &FrameLimits::default()).unwrap_err().iter().map(ToString::to_string).collect()
    }

    #[test]
    fn a_tensor_of_a_foreign_dtype_is_named_once_with_the_dtype_it_needs() {
        let mut problems = problems_of(&file_of(&[
            (AGENT_BOXES, Dtype::F32, vec![3, 7]),
            (AGENT_VELOCITY, Dtype::F32, vec![3, 2]),
            (AGENT_SCORE, Dtype::F64, vec![3]),
            (AGENT_CLASS, Dtype::I32, vec![3]),
            (EGO_VELOCITY, Dtype::F32, vec![2]),
        ]));
        problems.sort();
        assert_eq!(problems, ["tensor `agent_class` has dtype i32, expected i64", "tensor `agent_score` has dtype f64, expected f32"]);
    }

    #[test]
    fn boxes_with_a_batch_axis_say_so_and_the_other_tensors_are_checked_against_their_n() {
        let problems = problems_of(&file_of(&[
            (AGENT_BOXES, Dtype::F32, vec![1, 3, 7]),
            (AGENT_VELOCITY, Dtype::F32, vec![3, 2]),
            (AGENT_SCORE, Dtype::F32, vec![3]),
            (AGENT_CLASS, Dtype::I64, vec![3]),
            (EGO_VELOCITY, Dtype::F32, vec![2]),
        ]));
        assert_eq!(
            problems,
            ["tensor `agent_boxes` has shape [1, 3, 7], expected [N, 7] (a frame's agent tensors have no batch axis: drop the leading 1)"]
        );
    }

    #[test]
    fn boxes_of_another_dtype_still_give_n_and_boxes_of_another_rank_give_none() {
        let others = |n: usize| {
            vec![
                (AGENT_VELOCITY, Dtype::F32, vec![n, 2]),
                (AGENT_SCORE, Dtype::F32, vec![n]),
                (AGENT_CLASS, Dtype::I64, vec![n]),
                (EGO_VELOCITY, Dtype::F32, vec![2]),
            ]
        };
        let mut f16 = others(6);
        f16.push((AGENT_BOXES, Dtype::F16, vec![6, 7]));
        assert_eq!(problems_of(&file_of(&f16)), ["tensor `agent_boxes` has dtype f16, expected f32"]);
        let mut flat = others(6);
        flat.push((AGENT_BOXES, Dtype::F32, vec![42]));
        assert_eq!(problems_of(&file_of(&flat)), ["tensor `agent_boxes` has shape [42], expected [N, 7]"]);
        // With a known N the others are still held to it.
        let mut short = others(5);
        short.push((AGENT_BOXES, Dtype::F16, vec![6, 7]));
        assert!(problems_of(&file_of(&short)).contains(&String::from("tensor `agent_velocity` has shape [5, 2], expected [6, 2]")));
    }

    #[test]
    fn an_empty_frame_id_or_environment_is_named() {
        let tensors = [
            (AGENT_BOXES, Dtype::F32, vec![2, 7]),
            (AGENT_VELOCITY, Dtype::F32, vec![2, 2]),
            (AGENT_SCORE, Dtype::F32, vec![2]),
            (AGENT_CLASS, Dtype::I64, vec![2]),
            (EGO_VELOCITY, Dtype::F32, vec![2]),
        ];
        assert_eq!(
            problems_of(&file_with(&tensors, &[("frame_id", ""), ("environment", " ")])),
            [
                "metadata `frame_id`: is empty (leave it out for the file's stem)",
                "metadata `environment`: is empty (leave it out for `unknown`)"
            ]
        );
        let frame = parse_frame(
            &file_with(&tensors, &[("frame_id", "a"), ("environment", "rain")]),
            Path::new("f.safetensors"),
            &FrameLimits::default(),
        );
        assert!(frame.is_ok_and(|f| f.frame_id == "a" && f.environment == "rain"));
        let frame = parse_frame(&file_of(&tensors), Path::new("dir/scene7.safetensors"), &FrameLimits::default()).unwrap();
        assert_eq!((frame.frame_id.as_str(), frame.environment.as_str()), ("scene7", "unknown"));
    }

    #[test]
    fn the_first_bad_value_is_found_wherever_it_is() {
        assert_eq!(first_non_finite(&[]), None);
        assert_eq!(first_non_finite(&[1.0; 200]), None);
        for len in [1, 63, 64, 65, 130, 1000] {
            for at in [0, len / 2, len - 1] {
                for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                    let mut v = vec![0.5_f32; len];
                    v[at] = bad;
                    if at + 1 < len {
                        v[len - 1] = f32::NAN; // a later bad value does not hide the first
                    }
                    assert_eq!(first_non_finite(&v), Some(at), "len {len}, at {at}, {bad}");
                }
            }
        }
    }
}
