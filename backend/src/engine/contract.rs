//! The head contract of DESIGN.md section 3, checked when a model loads:
//! opset 17 or later, the removal mask, batch-1 inputs that broadcast
//! against it, agent inputs that agree on N and fix their feature widths,
//! and a plan output; every mismatch is named.

use anyhow::bail;
use cadet_api::{PlanFormat, Port};
use ort::value::{TensorElementType, ValueType};

use crate::engine::opset::MIN_OPSET;

pub const MASK_INPUT: &str = "agent_padding_mask";

/// What a head is, as checked against the contract.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Contract {
    pub inputs: Vec<Port>,
    pub outputs: Vec<Port>,
    pub plan_format: PlanFormat,
    pub plan_is_delta: bool,
    /// What the head's `cadet.plan_is_delta` metadata says, if anything.
    pub plan_is_delta_metadata: Option<bool>,
    /// Agent count the model fixes, if any.
    pub fixed_agents: Option<usize>,
}

fn dtype_name(ty: TensorElementType) -> &'static str {
    match ty {
        TensorElementType::Float32 => "f32",
        TensorElementType::Int64 => "i64",
        TensorElementType::Bool => "bool",
        TensorElementType::Uint8 => "u8",
        TensorElementType::Float16 => "f16",
        TensorElementType::Float64 => "f64",
        TensorElementType::Int32 => "i32",
        _ => "other",
    }
}

pub(super) fn ports(outlets: &[ort::value::Outlet]) -> anyhow::Result<Vec<Port>> {
    outlets
        .iter()
        .map(|o| match o.dtype() {
            ValueType::Tensor { ty, shape, .. } => {
                Ok(Port { name: o.name().to_string(), dtype: dtype_name(*ty).to_string(), shape: shape.iter().copied().collect() })
            }
            other => bail!("`{}` is {other}, not a tensor", o.name()),
        })
        .collect()
}

/// Checks a model's declared inputs and outputs against the contract,
/// naming everything that does not fit.
/// `plan_is_delta` is the head's `cadet.plan_is_delta` metadata, when it has
/// one; `opset` the version of the default ONNX domain it imports.
pub fn check_contract(inputs: Vec<Port>, outputs: Vec<Port>, plan_is_delta: Option<&str>, opset: Option<i64>) -> anyhow::Result<Contract> {
    let mut problems = Vec::new();
    match opset {
        Some(v) if v >= MIN_OPSET => {}
        // ONNX Runtime runs older opsets, but the contract fixes 17 (the
        // first with LayerNormalization), so every tool that reads a CADET
        // head can rely on it.
        Some(v) => problems.push(format!(
            "the model imports ONNX opset {v}; the contract needs {MIN_OPSET} or later: export it again with \
             opset_version={MIN_OPSET} (torch.onnx.export) or convert it (onnx.version_converter.convert_version)"
        )),
        None => problems.push(format!("the model imports no opset of the default ONNX domain; the contract needs {MIN_OPSET} or later")),
    }
    let batch_ok = |d: i64| d == -1 || d == 1;
    let mut fixed_agents = None;
    match inputs.iter().find(|p| p.name == MASK_INPUT) {
        None => problems.push(format!("no input `{MASK_INPUT}` (bool [B, N], true = agent removed): the head has no way to remove agents")),
        Some(p) if p.dtype != "bool" || p.shape.len() != 2 => {
            problems.push(format!("`{MASK_INPUT}` is {} {:?}, expected bool [B, N]", p.dtype, p.shape));
        }
        Some(p) => {
            if p.shape[0] != -1 {
                problems.push(format!("`{MASK_INPUT}` fixes the batch at {}: B must be dynamic (one row per removal)", p.shape[0]));
            }
            if p.shape[1] > 0 {
                fixed_agents = Some(p.shape[1] as usize);
            }
        }
    }
    for p in inputs.iter().filter(|p| p.name != MASK_INPUT) {
        if !matches!(p.dtype.as_str(), "f32" | "i64" | "bool" | "u8") {
            problems.push(format!("input `{}` has dtype {}; frames carry f32, i64, u8 or bool", p.name, p.dtype));
        }
        match p.shape.first() {
            None => problems.push(format!("input `{}` is a scalar; inputs need a leading batch axis of 1", p.name)),
            Some(&d) if !batch_ok(d) => problems.push(format!(
                "input `{}` declares a fixed batch of {d}: inputs are fed once at batch 1 and broadcast against the mask's B rows, \
                 so its batch dimension must be 1 or dynamic",
                p.name
            )),
            Some(_) => {}
        }
        if p.name.starts_with("agent_") {
            match p.shape.get(1) {
                None => problems.push(format!("agent input `{}` has no agent axis (expected [1, N, ...])", p.name)),
                Some(&n) if n > 0 => match fixed_agents {
                    Some(m) if m != n as usize => problems.push(format!("`{}` fixes N = {n} but `{MASK_INPUT}` has N = {m}", p.name)),
                    _ => fixed_agents = Some(n as usize),
                },
                Some(_) => {}
            }
            // A zero or mean substitute agent is one row of these widths,
            // the same for every frame (`Planner::query_dim`).
            for (axis, _) in p.shape.iter().enumerate().skip(2).filter(|&(_, &d)| d < 0) {
                problems.push(format!(
                    "agent input `{}` has a dynamic axis {axis} (shape {:?}): only B and N may be dynamic, \
                     an agent's feature width must be fixed",
                    p.name, p.shape
                ));
            }
        }
    }
    // A head that says nothing plans cumulative waypoints; one that says
    // something else than true or false would be guessed at.
    let plan_is_delta_metadata = match plan_is_delta.map(str::trim) {
        None => None,
        Some(v) if v.eq_ignore_ascii_case("true") => Some(true),
        Some(v) if v.eq_ignore_ascii_case("false") => Some(false),
        Some(v) => {
            problems.push(format!("metadata `cadet.plan_is_delta` must be true or false, got {v:?}"));
            None
        }
    };
    let plan_is_delta = plan_is_delta_metadata == Some(true);
    // One plan per mask row: an output that fixes B, or has no waypoints,
    // fails on every frame instead of here.
    let check_rows = |problems: &mut Vec<String>, p: &Port, axes: &[(usize, &str)]| {
        if let Some(&b) = p.shape.first().filter(|&&b| b > 0) {
            problems.push(format!("output `{}` fixes the batch at {b}: B must be dynamic (one plan per mask row)", p.name));
        }
        for &(axis, what) in axes {
            if p.shape.get(axis) == Some(&0) {
                problems.push(format!("output `{}` has {what} = 0", p.name));
            }
        }
    };
    // ONNX Runtime reports an output without shape information as [].
    let described = |p: &Port| {
        if p.shape.is_empty() { format!("{} with no declared shape", p.dtype) } else { format!("{} {:?}", p.dtype, p.shape) }
    };
    let find = |name: &str| outputs.iter().find(|p| p.name == name);
    let plan_format = if let Some(plan) = find("plan") {
        if plan.dtype != "f32" || plan.shape.len() != 3 || plan.shape[2] != 2 {
            problems.push(format!("output `plan` is {}, expected f32 [B, T, 2]", described(plan)));
        }
        check_rows(&mut problems, plan, &[(1, "T")]);
        PlanFormat::Plan
    } else if let (Some(modes), Some(scores)) = (find("plan_modes"), find("plan_scores")) {
        if modes.dtype != "f32" || modes.shape.len() != 5 || modes.shape[4] != 2 {
            problems.push(format!("output `plan_modes` is {}, expected f32 [B, C, K, T, 2]", described(modes)));
        }
        if scores.dtype != "f32" || scores.shape.len() != 3 {
            problems.push(format!("output `plan_scores` is {}, expected f32 [B, C, K]", described(scores)));
        }
        check_rows(&mut problems, modes, &[(1, "C (command groups)"), (2, "K (modes)"), (3, "T (waypoints)")]);
        check_rows(&mut problems, scores, &[]);
        PlanFormat::Modes
    } else {
        problems.push(format!(
            "no plan output: expected `plan` [B, T, 2], or `plan_modes` [B, C, K, T, 2] with `plan_scores` [B, C, K]; the model has {}",
            outputs.iter().map(|p| format!("`{}`", p.name)).collect::<Vec<_>>().join(", ")
        ));
        PlanFormat::Plan
    };
    if !problems.is_empty() {
        bail!("the model does not fit the CADET head contract:\n  - {}", problems.join("\n  - "));
    }
    Ok(Contract { inputs, outputs, plan_format, plan_is_delta, plan_is_delta_metadata, fixed_agents })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn port(name: &str, dtype: &str, shape: &[i64]) -> Port {
        Port { name: name.into(), dtype: dtype.into(), shape: shape.to_vec() }
    }

    fn check(plan: &[i64], delta: Option<&str>) -> Result<Contract, String> {
        let inputs = vec![port(MASK_INPUT, "bool", &[-1, -1]), port("agent_features", "f32", &[1, -1, 16])];
        check_contract(inputs, vec![port("plan", "f32", plan)], delta, Some(17)).map_err(|e| e.to_string())
    }

    #[test]
    fn an_opset_before_17_or_none_is_refused_at_load() {
        let inputs = || vec![port(MASK_INPUT, "bool", &[-1, -1])];
        let outputs = || vec![port("plan", "f32", &[-1, 6, 2])];
        assert!(check_contract(inputs(), outputs(), None, Some(18)).is_ok());
        let old = check_contract(inputs(), outputs(), None, Some(16)).unwrap_err().to_string();
        assert!(old.contains("imports ONNX opset 16; the contract needs 17 or later"), "{old}");
        let none = check_contract(inputs(), outputs(), None, None).unwrap_err().to_string();
        assert!(none.contains("no opset of the default ONNX domain"), "{none}");
    }

    #[test]
    fn an_agent_input_with_a_dynamic_feature_width_is_refused_at_load() {
        let outputs = || vec![port("plan", "f32", &[-1, 6, 2])];
        let inputs = |shape: &[i64]| vec![port(MASK_INPUT, "bool", &[-1, -1]), port("agent_features", "f32", shape)];
        assert!(check_contract(inputs(&[1, -1, 16]), outputs(), None, Some(17)).is_ok());
        assert!(check_contract(inputs(&[-1, -1, 4, 4]), outputs(), None, Some(17)).is_ok());
        let err = check_contract(inputs(&[1, -1, -1]), outputs(), None, Some(17)).unwrap_err().to_string();
        assert!(
            err.contains("agent input `agent_features` has a dynamic axis 2 (shape [1, -1, -1]): only B and N may be dynamic"),
            "{err}"
        );
    }

    #[test]
    fn a_plan_output_that_fixes_its_batch_or_has_no_waypoints_is_refused_at_load() {
        assert!(check(&[-1, 6, 2], None).is_ok());
        assert!(check(&[1, 6, 2], None).unwrap_err().contains("output `plan` fixes the batch at 1: B must be dynamic"));
        assert!(check(&[-1, 0, 2], None).unwrap_err().contains("output `plan` has T = 0"));
        assert!(check(&[], None).unwrap_err().contains("output `plan` is f32 with no declared shape, expected f32 [B, T, 2]"));
    }

    #[test]
    fn plan_modes_without_groups_or_modes_are_refused_at_load() {
        let inputs = vec![port(MASK_INPUT, "bool", &[-1, -1])];
        let outputs = |c: i64, k: i64| vec![port("plan_modes", "f32", &[-1, c, k, 6, 2]), port("plan_scores", "f32", &[-1, c, k])];
        assert!(check_contract(inputs.clone(), outputs(3, 6), None, Some(17)).is_ok());
        let err = check_contract(inputs.clone(), outputs(3, 0), None, Some(17)).unwrap_err().to_string();
        assert!(err.contains("output `plan_modes` has K (modes) = 0"), "{err}");
        let err = check_contract(inputs, outputs(0, 6), None, Some(17)).unwrap_err().to_string();
        assert!(err.contains("output `plan_modes` has C (command groups) = 0"), "{err}");
    }

    #[test]
    fn plan_is_delta_metadata_is_true_or_false_and_nothing_else() {
        assert!(!check(&[-1, 6, 2], None).unwrap().plan_is_delta);
        assert_eq!(check(&[-1, 6, 2], None).unwrap().plan_is_delta_metadata, None);
        assert!(check(&[-1, 6, 2], Some(" TRUE ")).unwrap().plan_is_delta);
        assert!(!check(&[-1, 6, 2], Some("false")).unwrap().plan_is_delta);
        assert_eq!(check(&[-1, 6, 2], Some("false")).unwrap().plan_is_delta_metadata, Some(false));
        assert!(check(&[-1, 6, 2], Some("maybe")).unwrap_err().contains("`cadet.plan_is_delta` must be true or false, got \"maybe\""));
    }
}
