//! The ONNX engine: an `ort` planner that implements the core's `Planner`
//! for any planning head that meets the contract of DESIGN.md section 3.
//!
//! One frame is planned under a whole batch of removal masks in **one call**:
//! the agent inputs (`agent_*`, `[1, N, ...]`) and every other input
//! (`[1, ...]`) are fed once at batch 1 and only `agent_padding_mask`
//! (`[B, N]`, true = removed) varies, so the head projects the agents once
//! per frame. Rows that *substitute* a query (zero / mean removal) change the
//! agent inputs themselves, so each costs one batch-1 call.
//!
//! The model is checked against the contract when it loads ([`contract`]),
//! and every frame against the model before it is planned; each mismatch is
//! named. [`runtime`] finds and starts ONNX Runtime.

pub(crate) mod contract;
pub(crate) mod opset;
pub(crate) mod runtime;

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{Context, anyhow};
use cadet_api::{PlanFormat, Port};
use cadet_core::planner::{Fill, PlanBatch, PlanError, Planner, RemovalBatch};
use ndarray::{ArrayViewD, IxDyn};
use ort::session::Session;
use ort::value::TensorRef;

use crate::engine::contract::{Contract, MASK_INPUT, check_contract, ports};
use crate::engine::runtime::session_builder;
use crate::frames::{Frame, Tensor, Values};
use crate::settings::EngineSettings;

/// Why a head did not load, by whose fault: ONNX Runtime's (the library
/// or its session settings; no model would load) or the model's (the file,
/// or the contract of DESIGN.md section 3). Python answers the first with
/// `RuntimeError`, the second with `ContractError`. Both carry the whole
/// message: `{:#}` prints its chain.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The ONNX Runtime library is missing, not a library or another than
    /// the one loaded; or a session cannot be set up (threads, the CUDA
    /// provider).
    #[error(transparent)]
    Runtime(anyhow::Error),
    /// The file is missing, a directory or not a model ONNX Runtime can
    /// load, or the model does not fit the contract.
    #[error(transparent)]
    Model(anyhow::Error),
}

/// A loaded planning head.
#[derive(Debug)]
pub struct OnnxPlanner {
    session: Mutex<Session>,
    pub contract: Contract,
    pub path: PathBuf,
}

impl OnnxPlanner {
    pub fn load(path: &Path, settings: &EngineSettings) -> Result<Self, LoadError> {
        if path.is_dir() {
            return Err(LoadError::Model(anyhow!("model {} is a directory, not an ONNX file (a head is one .onnx file)", path.display())));
        }
        if !path.exists() {
            return Err(LoadError::Model(anyhow!("model {} does not exist", path.display())));
        }
        if !path.is_file() {
            return Err(LoadError::Model(anyhow!("model {} is not a regular file (a head is one .onnx file)", path.display())));
        }
        let builder = session_builder(settings).map_err(LoadError::Runtime)?;
        Self::load_model(path, builder).map_err(LoadError::Model)
    }

    /// The model's part of [`Self::load`], with a working session builder.
    fn load_model(path: &Path, mut builder: ort::session::builder::SessionBuilder) -> anyhow::Result<Self> {
        let session = builder.commit_from_file(path).map_err(|e| anyhow!("cannot load the ONNX model {}: {e}", path.display()))?;
        let inputs = ports(session.inputs()).with_context(|| format!("model {}", path.display()))?;
        let outputs = ports(session.outputs()).with_context(|| format!("model {}", path.display()))?;
        let plan_is_delta = session.metadata().ok().and_then(|m| m.custom("cadet.plan_is_delta"));
        let opset = std::fs::File::open(path)
            .and_then(|file| opset::default_domain_opset(&mut std::io::BufReader::new(file)))
            .map_err(|e| anyhow!("cannot read the opset of the ONNX model {}: {e}", path.display()))?;
        let contract =
            check_contract(inputs, outputs, plan_is_delta.as_deref(), opset).with_context(|| format!("model {}", path.display()))?;
        Ok(Self { session: Mutex::new(session), contract, path: path.to_path_buf() })
    }

    /// Every way a frame disagrees with this model, named.
    pub fn check_frame(&self, frame: &Frame) -> Result<(), String> {
        let n = frame.agents.len();
        let mut problems = Vec::new();
        if let Some(m) = self.contract.fixed_agents
            && m != n
        {
            problems.push(format!("the model takes exactly {m} agents, the frame has {n}"));
        }
        for port in self.contract.inputs.iter().filter(|p| p.name != MASK_INPUT) {
            let Some(t) = frame.inputs.get(&port.name) else {
                problems.push(format!(
                    "the model needs input `{}` ({} {:?} without the batch axis); the frame has no such tensor",
                    port.name,
                    port.dtype,
                    &port.shape[1..]
                ));
                continue;
            };
            if t.values.dtype_name() != port.dtype {
                problems.push(format!("tensor `{}` is {}, the model wants {}", port.name, t.values.dtype_name(), port.dtype));
            }
            let declared = &port.shape[1..];
            let fits = declared.len() == t.shape.len() && declared.iter().zip(&t.shape).all(|(&d, &s)| d < 0 || d as usize == s);
            if !fits {
                problems.push(format!(
                    "tensor `{}` has shape {:?}, the model declares {:?} (without the batch axis)",
                    port.name, t.shape, declared
                ));
            }
            if port.name.starts_with("agent_") && t.shape.first() != Some(&n) {
                problems.push(format!(
                    "agent tensor `{}` has {} rows but the frame has N = {n} agents",
                    port.name,
                    t.shape.first().copied().unwrap_or(0)
                ));
            }
        }
        if self.contract.plan_format == PlanFormat::Modes
            && frame.inputs.contains_key("command")
            && let Some(groups) = self.declared_groups()
            && let Err(e) = command_index(frame, groups)
        {
            problems.push(e);
        }
        if let (Some(head), Some(frame)) = (self.contract.plan_is_delta_metadata, frame.plan_is_delta)
            && head != frame
        {
            problems.push(format!(
                "the frame's metadata says plan_is_delta={frame}, the head's says cadet.plan_is_delta={head}: one of them is wrong"
            ));
        }
        if problems.is_empty() { Ok(()) } else { Err(problems.join("; ")) }
    }

    /// The waypoints T the plan output declares, when it fixes them.
    fn declared_horizon(&self) -> Option<usize> {
        let plan = self.contract.outputs.iter().find(|p| p.name == "plan" || p.name == "plan_modes")?;
        plan.shape.len().checked_sub(2).and_then(|axis| usize::try_from(plan.shape[axis]).ok()).filter(|&t| t > 0)
    }

    /// The command groups C that `plan_modes` declares, when it fixes them.
    fn declared_groups(&self) -> Option<usize> {
        let modes = self.contract.outputs.iter().find(|p| p.name == "plan_modes")?;
        modes.shape.get(1).and_then(|&c| usize::try_from(c).ok()).filter(|&c| c > 0)
    }

    fn is_delta(&self, frame: &Frame) -> bool {
        self.contract.plan_is_delta || frame.plan_is_delta == Some(true)
    }

    /// One forward pass: `masks` is `rows x N`, `agent_override` optionally
    /// replaces agent inputs (for substitution rows).
    fn run(
        &self,
        frame: &Frame,
        rows: usize,
        masks: &[bool],
        agent_override: Option<&[(String, Tensor)]>,
    ) -> Result<Vec<[f64; 2]>, PlanError> {
        let n = frame.agents.len();
        let backend = |e: ort::Error| PlanError::Backend(e.to_string());
        let mask = ndarray::ArrayView2::from_shape((rows, n), masks).map_err(|e| PlanError::Backend(e.to_string()))?;
        // Names borrowed, tensors viewed in place: a call allocates nothing
        // of its own per input (profiled: the names and an output copy were
        // most of the engine's time outside ONNX Runtime).
        let mut inputs: Vec<(&str, ort::session::SessionInputValue<'_>)> = Vec::with_capacity(self.contract.inputs.len());
        inputs.push((MASK_INPUT, TensorRef::from_array_view(mask).map_err(backend)?.into()));
        for port in self.contract.inputs.iter().filter(|p| p.name != MASK_INPUT) {
            let tensor = agent_override
                .and_then(|o| o.iter().find(|(name, _)| *name == port.name).map(|(_, t)| t))
                .or_else(|| frame.inputs.get(&port.name))
                .ok_or_else(|| PlanError::Backend(format!("frame has no input `{}`", port.name)))?;
            let mut shape = vec![1];
            shape.extend(&tensor.shape);
            let value: ort::session::SessionInputValue<'_> = match &tensor.values {
                Values::F32(v) => TensorRef::from_array_view(view(&shape, v)?).map_err(backend)?.into(),
                Values::I64(v) => TensorRef::from_array_view(view(&shape, v)?).map_err(backend)?.into(),
                Values::U8(v) => TensorRef::from_array_view(view(&shape, v)?).map_err(backend)?.into(),
                Values::Bool(v) => TensorRef::from_array_view(view(&shape, v)?).map_err(backend)?.into(),
            };
            inputs.push((port.name.as_str(), value));
        }
        // A panic elsewhere while the lock was held leaves ONNX Runtime's
        // session as it was: the head stays usable.
        let mut session = self.session.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let outputs = session.run(inputs).map_err(|e| {
            let text = e.to_string();
            if text.contains("broadcast") {
                PlanError::Backend(format!(
                    "the model's batch dimension does not broadcast (agent inputs are fed at batch 1, the mask at batch {rows}): {text}"
                ))
            } else {
                PlanError::Backend(text)
            }
        })?;
        // Outputs are read where ONNX Runtime left them, not copied.
        let extract = |name: &str| -> Result<(Vec<usize>, &[f32]), PlanError> {
            let value = outputs.get(name).ok_or_else(|| PlanError::Backend(format!("the model produced no `{name}`")))?;
            let (shape, data) = value.try_extract_tensor::<f32>().map_err(backend)?;
            let shape = shape.iter().map(|&d| usize::try_from(d).unwrap_or(0)).collect();
            Ok((shape, data))
        };
        let delta = self.is_delta(frame);
        let declared = |t: usize| match self.declared_horizon() {
            Some(d) if d != t => Err(PlanError::Backend(format!("the plan came back with T = {t} waypoints; the head declares {d}"))),
            _ => Ok(()),
        };
        let mut points = Vec::with_capacity(rows * self.horizon());
        match self.contract.plan_format {
            PlanFormat::Plan => {
                let (shape, data) = extract("plan")?;
                if shape.len() != 3 || shape[0] != rows || shape[1] == 0 || shape[2] != 2 || data.len() != rows * shape[1] * 2 {
                    return Err(PlanError::Backend(format!("`plan` came back as {shape:?}, expected [{rows}, T, 2] with T > 0")));
                }
                declared(shape[1])?;
                for r in 0..rows {
                    let t = shape[1];
                    push_plan(&mut points, &data[r * t * 2..(r + 1) * t * 2], delta);
                }
            }
            PlanFormat::Modes => {
                let (ms, modes) = extract("plan_modes")?;
                let (ss, scores) = extract("plan_scores")?;
                let fits = ms.len() == 5 && ms[0] == rows && ms[1..4].iter().all(|&d| d > 0) && ms[4] == 2;
                if !fits || ss.len() != 3 || ss[0] != rows || ss[1] != ms[1] || ss[2] != ms[2] {
                    return Err(PlanError::Backend(format!(
                        "`plan_modes` came back as {ms:?} and `plan_scores` as {ss:?}: expected [{rows}, C, K, T, 2] and [{rows}, C, K] \
                         with C, K and T above 0"
                    )));
                }
                let (c_count, k_count, t) = (ms[1], ms[2], ms[3]);
                declared(t)?;
                if modes.len() != rows * c_count * k_count * t * 2 || scores.len() != rows * c_count * k_count {
                    return Err(PlanError::Backend(format!(
                        "`plan_modes` or `plan_scores` holds another number of values than its shape {ms:?} says"
                    )));
                }
                let command = command_index(frame, c_count).map_err(PlanError::Backend)?;
                for r in 0..rows {
                    let row_scores = &scores[(r * c_count + command) * k_count..(r * c_count + command + 1) * k_count];
                    // A NaN score would win or lose by its sign bit alone.
                    if let Some(bad) = row_scores.iter().find(|s| !s.is_finite()) {
                        return Err(PlanError::Backend(format!("the planner returned a non-finite mode score ({bad}) in `plan_scores`")));
                    }
                    let best = (0..k_count).max_by(|&a, &b| row_scores[a].total_cmp(&row_scores[b])).unwrap_or(0);
                    let start = (((r * c_count + command) * k_count) + best) * t * 2;
                    push_plan(&mut points, &modes[start..start + t * 2], delta);
                }
            }
        }
        Ok(points)
    }
}

fn view<'a, T>(shape: &[usize], data: &'a [T]) -> Result<ArrayViewD<'a, T>, PlanError> {
    ArrayViewD::from_shape(IxDyn(shape), data)
        .map_err(|e| PlanError::Backend(format!("tensor of {} values does not have shape {shape:?}: {e}", data.len())))
}

fn push_plan(points: &mut Vec<[f64; 2]>, flat: &[f32], delta: bool) {
    let (mut x, mut y) = (0.0, 0.0);
    for step in flat.chunks_exact(2) {
        if delta {
            x += f64::from(step[0]);
            y += f64::from(step[1]);
            points.push([x, y]);
        } else {
            points.push([f64::from(step[0]), f64::from(step[1])]);
        }
    }
}

/// The frame's command (one-hot `command`, order Right, Left, Straight);
/// Straight (the last group) when the frame carries none. A command of
/// another length than the head's groups, or not one-hot, is an error: it
/// would pick a group silently.
fn command_index(frame: &Frame, groups: usize) -> Result<usize, String> {
    let Some(t) = frame.inputs.get("command") else { return Ok(groups - 1) };
    let values: Vec<f64> = match &t.values {
        Values::F32(v) => v.iter().map(|&x| f64::from(x)).collect(),
        Values::I64(v) => v.iter().map(|&x| x as f64).collect(),
        Values::U8(v) => v.iter().map(|&x| f64::from(x)).collect(),
        Values::Bool(v) => v.iter().map(|&x| f64::from(u8::from(x))).collect(),
    };
    one_hot(&values, groups).ok_or_else(|| {
        let order = if groups == 3 { " (order Right, Left, Straight)" } else { "" };
        format!("the frame's `command` is {values:?}; the head's plans come in {groups} command groups, so it must be one-hot of length {groups}{order}")
    })
}

/// The index of the single 1 of a one-hot vector of length `len`.
fn one_hot(values: &[f64], len: usize) -> Option<usize> {
    let hot = values.iter().position(|&v| v == 1.0)?;
    (values.len() == len && values.iter().enumerate().all(|(i, &v)| v == if i == hot { 1.0 } else { 0.0 })).then_some(hot)
}

impl Planner for OnnxPlanner {
    type Scene = Frame;

    fn horizon(&self) -> usize {
        self.declared_horizon().unwrap_or(6)
    }

    fn query_dim(&self) -> usize {
        self.contract
            .inputs
            .iter()
            .filter(|p| p.name.starts_with("agent_") && p.name != MASK_INPUT)
            // The contract fixes every axis after N, so the width is the same for every frame.
            .map(|p| p.shape.iter().skip(2).map(|&d| d.max(0) as usize).product::<usize>())
            .sum()
    }

    /// The concatenation of every agent input's row, per agent, in the
    /// model's input order.
    fn queries(&self, frame: &Frame, out: &mut Vec<f64>) {
        let agent_inputs: Vec<&Tensor> = self.agent_ports().filter_map(|p| frame.inputs.get(&p.name)).collect();
        for i in 0..frame.agents.len() {
            for t in &agent_inputs {
                let width = t.shape.iter().skip(1).product::<usize>();
                match &t.values {
                    Values::F32(v) => out.extend(v[i * width..(i + 1) * width].iter().map(|&x| f64::from(x))),
                    Values::I64(v) => out.extend(v[i * width..(i + 1) * width].iter().map(|&x| x as f64)),
                    Values::U8(v) => out.extend(v[i * width..(i + 1) * width].iter().map(|&x| f64::from(x))),
                    Values::Bool(v) => out.extend(v[i * width..(i + 1) * width].iter().map(|&x| f64::from(u8::from(x)))),
                }
            }
        }
    }

    fn plan_batch(&self, frame: &Frame, batch: &RemovalBatch) -> Result<PlanBatch, PlanError> {
        let n = frame.agents.len();
        if batch.n_agents() != n {
            return Err(PlanError::Backend(format!("batch is for {} agents, the frame has {n}", batch.n_agents())));
        }
        if batch.rows() == 0 {
            return PlanBatch::new(self.horizon(), Vec::new());
        }
        // All dropping rows in one call.
        let drop_rows: Vec<usize> = (0..batch.rows()).filter(|&r| batch.fill(r) == Fill::Drop).collect();
        if drop_rows.len() == batch.rows() {
            // Every row drops (the mask operator, the usual case): the batch's
            // rows are the call's mask as they are, and its plans the batch's.
            let points = self.run(frame, batch.rows(), batch.removed_rows(), None)?;
            return PlanBatch::new(points.len() / batch.rows(), points);
        }
        let mut rows: Vec<Option<Vec<[f64; 2]>>> = vec![None; batch.rows()];
        if !drop_rows.is_empty() {
            let masks: Vec<bool> = drop_rows.iter().flat_map(|&r| batch.removed(r).iter().copied()).collect();
            let points = self.run(frame, drop_rows.len(), &masks, None)?;
            let t = points.len() / drop_rows.len();
            for (k, &r) in drop_rows.iter().enumerate() {
                rows[r] = Some(points[k * t..(k + 1) * t].to_vec());
            }
        }
        // Substitution rows: the agent inputs change, one call each.
        for r in (0..batch.rows()).filter(|&r| batch.fill(r) != Fill::Drop) {
            let Fill::Substitute(k) = batch.fill(r) else { continue };
            let query = batch.substitute(k).ok_or(PlanError::MissingSubstitute { index: k })?;
            let overrides = self.substituted(frame, batch.removed(r), query)?;
            rows[r] = Some(self.run(frame, 1, &vec![false; n], Some(&overrides))?);
        }
        let points: Vec<[f64; 2]> = rows.into_iter().flatten().flatten().collect();
        PlanBatch::new(points.len() / batch.rows().max(1), points)
    }
}

impl OnnxPlanner {
    fn agent_ports(&self) -> impl Iterator<Item = &Port> {
        self.contract.inputs.iter().filter(|p| p.name.starts_with("agent_") && p.name != MASK_INPUT)
    }

    /// The agent inputs with the removed agents' rows replaced by `query`
    /// (laid out as [`Planner::queries`] lays it out).
    fn substituted(&self, frame: &Frame, removed: &[bool], query: &[f64]) -> Result<Vec<(String, Tensor)>, PlanError> {
        let mut offset = 0;
        let mut out = Vec::new();
        for port in self.agent_ports() {
            let t = frame.inputs.get(&port.name).ok_or_else(|| PlanError::Backend(format!("frame has no input `{}`", port.name)))?;
            let width = t.shape.iter().skip(1).product::<usize>();
            let part = query
                .get(offset..offset + width)
                .ok_or_else(|| PlanError::Backend(format!("substitute query has {} values, too few for `{}`", query.len(), port.name)))?;
            offset += width;
            let mut t = t.clone();
            for (i, _) in removed.iter().enumerate().filter(|(_, gone)| **gone) {
                let rows = i * width..(i + 1) * width;
                match &mut t.values {
                    Values::F32(v) => fill(&mut v[rows], part, |s| s as f32),
                    Values::I64(v) => fill(&mut v[rows], part, |s| s.round() as i64),
                    Values::U8(v) => fill(&mut v[rows], part, |s| s.round().clamp(0.0, 255.0) as u8),
                    Values::Bool(v) => fill(&mut v[rows], part, |s| s >= 0.5),
                }
            }
            out.push((port.name.clone(), t));
        }
        Ok(out)
    }
}

/// Overwrites `dest` with `source` converted element by element.
fn fill<T>(dest: &mut [T], source: &[f64], convert: impl Fn(f64) -> T) {
    for (d, &s) in dest.iter_mut().zip(source) {
        *d = convert(s);
    }
}

#[cfg(test)]
mod tests {
    use super::one_hot;

    #[test]
    fn a_command_is_one_hot_of_the_heads_length_or_refused() {
        assert_eq!(one_hot(&[0.0, 0.0, 1.0], 3), Some(2));
        assert_eq!(one_hot(&[1.0, 0.0, 0.0], 3), Some(0));
        assert_eq!(one_hot(&[0.0, 0.0, 1.0], 2), None, "three values for two groups");
        assert_eq!(one_hot(&[0.0, 0.0, 0.0], 3), None, "no group");
        assert_eq!(one_hot(&[1.0, 0.0, 1.0], 3), None, "two groups");
        assert_eq!(one_hot(&[-1.0, 0.0, 1.0], 3), None);
        assert_eq!(one_hot(&[0.0, f64::NAN, 1.0], 3), None);
    }
}
