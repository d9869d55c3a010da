//! `cadet frames synth`: SpurGen scenes as frame files (DESIGN.md section
//! 4), with agent features that encode the physical attributes (the planted
//! fixture head reads them), the logged expert trajectory and the other
//! agents' future boxes, so the real-data path can be checked end to end
//! against construction ground truth.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use cadet_core::bench::mock_planner::{MockPlanner, PlannerVariant};
use cadet_core::bench::spurgen::{Category, PLAN_DT_S, PLAN_STEPS, Role, SpurGenConfig, SpurScene, generate};
use cadet_core::planner::{Fill, Planner, RemovalBatch};
use safetensors::Dtype;
use safetensors::tensor::TensorView;

/// Feature layout of synthetic frames' `agent_features` (the planted
/// fixture head reads the same layout).
const SYNTH_FEATURES: [&str; 16] = [
    "x",
    "y",
    "vx",
    "vy",
    "length",
    "width",
    "sin_yaw",
    "cos_yaw",
    "score",
    "appearance",
    "is_vehicle",
    "is_pedestrian",
    "is_tree",
    "is_mailbox",
    "is_billboard",
    "bias",
];

/// Writes SpurGen scenes as frame files; returns the paths written.
pub fn synth(out: &Path, scenes: usize, seed: u64, noise: f64) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let expert = expert_planner();
    let mut written = Vec::new();
    for scene in generate(&SpurGenConfig { scenes, seed, noise }) {
        let path = out.join(format!("seed{seed}-scene{:04}.safetensors", scene.id));
        write_synth_frame(&path, &scene, seed, &expert)?;
        written.push(path);
    }
    Ok(written)
}

/// The "logged" expert: the default mock planner without its shortcuts, so
/// it brakes for causal hazards only.
fn expert_planner() -> MockPlanner {
    let mut p = MockPlanner::new(PlannerVariant::Default);
    p.gains.mailbox_mps2 = 0.0;
    p.gains.billboard_mps2 = 0.0;
    p
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn write_synth_frame(path: &Path, scene: &SpurScene, seed: u64, expert: &MockPlanner) -> anyhow::Result<()> {
    let n = scene.perceived.len();
    let class_names: Vec<&str> = Category::ALL.iter().map(|c| c.name()).collect();
    let mut boxes = Vec::with_capacity(n * 7);
    let mut velocity = Vec::with_capacity(n * 2);
    let mut score = Vec::with_capacity(n);
    let mut class = Vec::with_capacity(n * 8);
    let mut features = Vec::with_capacity(n * 16);
    for (p, t) in scene.perceived.iter().zip(&scene.truth) {
        let height = match t.category {
            Category::Vehicle => 1.6,
            Category::Pedestrian => 1.75,
            Category::Tree => 6.0,
            Category::Mailbox => 1.2,
            Category::Billboard => 4.0,
        };
        boxes.extend([p.x_m, p.y_m, 0.5 * height, p.length_m, p.width_m, height, p.yaw_rad].map(|v| v as f32));
        velocity.extend([p.vx_mps as f32, p.vy_mps as f32]);
        score.push(p.confidence as f32);
        class.extend(i64::try_from(t.category.index()).unwrap_or(i64::MAX).to_le_bytes());
        let mut onehot = [0.0; 5];
        onehot[t.category.index()] = 1.0;
        let row = [
            p.x_m,
            p.y_m,
            p.vx_mps,
            p.vy_mps,
            p.length_m,
            p.width_m,
            p.yaw_rad.sin(),
            p.yaw_rad.cos(),
            p.confidence,
            t.appearance,
            onehot[0],
            onehot[1],
            onehot[2],
            onehot[3],
            onehot[4],
            1.0,
        ];
        features.extend(row.map(|v| v as f32));
    }
    // Logged trajectory: the expert's plan on the true scene.
    let mut truth_scene = scene.clone();
    truth_scene.perceived = scene.truth.iter().map(|t| t.state).collect();
    let mut full_scene = RemovalBatch::new(n);
    full_scene.push_with(Fill::Drop, |_| false);
    let plans = expert.plan_batch(&truth_scene, &full_scene).context("expert plan")?;
    let gt_plan: Vec<f32> = plans.plan(0).iter().flat_map(|p| [p[0] as f32, p[1] as f32]).collect();
    let mut future = Vec::with_capacity(PLAN_STEPS * n * 7);
    for k in 1..=PLAN_STEPS {
        let t = k as f64 * PLAN_DT_S;
        for truth in &scene.truth {
            let s = &truth.state;
            future.extend([s.x_m + s.vx_mps * t, s.y_m + s.vy_mps * t, 0.8, s.length_m, s.width_m, 1.6, s.yaw_rad].map(|v| v as f32));
        }
    }
    let ego = [scene.ego.vx_mps as f32, scene.ego.vy_mps as f32];
    let tensors: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
        ("agent_boxes", Dtype::F32, vec![n, 7], f32_bytes(&boxes)),
        ("agent_velocity", Dtype::F32, vec![n, 2], f32_bytes(&velocity)),
        ("agent_class", Dtype::I64, vec![n], class),
        ("agent_score", Dtype::F32, vec![n], f32_bytes(&score)),
        ("ego_velocity", Dtype::F32, vec![2], f32_bytes(&ego)),
        ("agent_features", Dtype::F32, vec![n, 16], f32_bytes(&features)),
        ("ego_features", Dtype::F32, vec![2], f32_bytes(&ego)),
        ("gt_plan", Dtype::F32, vec![PLAN_STEPS, 2], f32_bytes(&gt_plan)),
        ("gt_plan_mask", Dtype::U8, vec![PLAN_STEPS], vec![1; PLAN_STEPS]),
        ("gt_future_boxes", Dtype::F32, vec![PLAN_STEPS, n, 7], f32_bytes(&future)),
        ("gt_future_mask", Dtype::U8, vec![PLAN_STEPS, n], vec![1; PLAN_STEPS * n]),
    ];
    let views = tensors
        .iter()
        .map(|(name, dtype, shape, data)| {
            Ok((*name, TensorView::new(*dtype, shape.clone(), data).with_context(|| format!("tensor {name}"))?))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let planted: Vec<usize> = scene.truth.iter().enumerate().filter(|(_, t)| t.category == Category::Mailbox).map(|(i, _)| i).collect();
    let roles: Vec<&str> = scene
        .truth
        .iter()
        .map(|t| match t.role {
            Role::Causal => "causal",
            Role::Benign => "benign",
            Role::Spurious => "spurious",
        })
        .collect();
    let metadata: HashMap<String, String> = [
        ("frame_id", format!("spurgen-seed{seed}-scene{:04}", scene.id)),
        ("environment", scene.environment.name().to_string()),
        ("class_names", serde_json::to_string(&class_names)?),
        ("timestep_s", format!("{PLAN_DT_S}")),
        ("plan_is_delta", "false".to_string()),
        ("cadet.planted_spurious", serde_json::to_string(&planted)?),
        ("cadet.roles", serde_json::to_string(&roles)?),
        ("cadet.agent_features", serde_json::to_string(&SYNTH_FEATURES)?),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let bytes = safetensors::serialize(views, Some(metadata)).context("serialising the frame")?;
    let bytes = with_sorted_metadata(&bytes)?;
    let tmp = path.with_extension("safetensors.tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// The same file with the header's `__metadata__` keys in sorted order.
///
/// safetensors takes the metadata as a `HashMap` and writes it in that map's
/// order, which is seeded per process: the same scene gave different bytes
/// on every run. Tensor offsets count from the end of the header, so only
/// the header is rewritten (padded to 8 bytes, as safetensors pads it).
fn with_sorted_metadata(file: &[u8]) -> anyhow::Result<Vec<u8>> {
    let header_len = file.get(..8).and_then(|b| <[u8; 8]>::try_from(b).ok()).map(u64::from_le_bytes).context("a header length")?;
    let header_end =
        usize::try_from(header_len).ok().and_then(|n| n.checked_add(8)).filter(|&end| end <= file.len()).context("a header")?;
    let mut header: serde_json::Map<String, serde_json::Value> = serde_json::from_slice(&file[8..header_end]).context("the header")?;
    if let Some(serde_json::Value::Object(metadata)) = header.get_mut("__metadata__") {
        metadata.sort_keys();
    }
    let mut text = serde_json::to_vec(&header)?;
    text.resize(text.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + text.len() + file.len() - header_end);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&file[header_end..]);
    Ok(out)
}
