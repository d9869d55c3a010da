//! `cadet frames synth`: SpurGen scenes as frame files (DESIGN.md section
//! 4), with agent features that encode the physical attributes (the planted
//! fixture head reads them), the logged expert trajectory and the other
//! agents' future boxes, so the real-data path can be checked end to end
//! against construction ground truth.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use cadet_core::bench::mock_planner::{MockPlanner, PlannerVariant};
use cadet_core::bench::spurgen::{Category, PLAN_DT_S, PLAN_STEPS, Role, SpurGenConfig, SpurScene, generate};
use cadet_core::planner::{Fill, Planner, RemovalBatch};

use super::write::write_frame;
use super::{FrameLimits, Tensor, Values};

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

/// The most frames one `cadet frames synth` writes: a set ten times the
/// server's default upload limit (10 000 frames), a few hundred MB of files;
/// SpurGen's scenes are generated in memory before they are written.
pub const MAX_SYNTH_SCENES: usize = 100_000;

/// The file of scene `id` of seed `seed`.
fn synth_path(out: &Path, seed: u64, id: usize) -> PathBuf {
    out.join(format!("seed{seed}-scene{id:04}.safetensors"))
}

/// Writes SpurGen scenes as frame files into the folder `out` (made when
/// missing; `main.rs` refuses an `out` that is a file as a bad flag);
/// returns the paths written. Never over a file already there: its name
/// says nothing of the noise level it was written with.
pub fn synth(out: &Path, config: &SpurGenConfig) -> anyhow::Result<Vec<PathBuf>> {
    let (scenes, seed) = (config.scenes(), config.seed());
    let taken: Vec<PathBuf> = (0..scenes).map(|id| synth_path(out, seed, id)).filter(|p| p.exists()).collect();
    if let Some(first) = taken.first() {
        anyhow::bail!(
            "{} already holds {} of the {scenes} frame files this would write ({}{}); synth never overwrites: choose an empty folder or remove them",
            out.display(),
            taken.len(),
            first.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
            if taken.len() > 1 { ", ..." } else { "" }
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let expert = expert_planner();
    let mut written = Vec::new();
    for scene in generate(config) {
        let path = synth_path(out, seed, scene.id);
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

fn write_synth_frame(path: &Path, scene: &SpurScene, seed: u64, expert: &MockPlanner) -> anyhow::Result<()> {
    let n = scene.perceived.len();
    let class_names: Vec<&str> = Category::ALL.iter().map(|c| c.name()).collect();
    let mut boxes = Vec::with_capacity(n * 7);
    let mut velocity = Vec::with_capacity(n * 2);
    let mut score = Vec::with_capacity(n);
    let mut class = Vec::with_capacity(n);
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
        class.push(i64::try_from(t.category.index()).unwrap_or(i64::MAX));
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
    let f32s = |shape: Vec<usize>, v: Vec<f32>| Tensor { shape, values: Values::F32(v) };
    let tensors: BTreeMap<String, Tensor> = [
        ("agent_boxes", f32s(vec![n, 7], boxes)),
        ("agent_velocity", f32s(vec![n, 2], velocity)),
        ("agent_class", Tensor { shape: vec![n], values: Values::I64(class) }),
        ("agent_score", f32s(vec![n], score)),
        ("ego_velocity", f32s(vec![2], ego.to_vec())),
        ("agent_features", f32s(vec![n, 16], features)),
        ("ego_features", f32s(vec![2], ego.to_vec())),
        ("gt_plan", f32s(vec![PLAN_STEPS, 2], gt_plan)),
        ("gt_plan_mask", Tensor { shape: vec![PLAN_STEPS], values: Values::U8(vec![1; PLAN_STEPS]) }),
        ("gt_future_boxes", f32s(vec![PLAN_STEPS, n, 7], future)),
        ("gt_future_mask", Tensor { shape: vec![PLAN_STEPS, n], values: Values::U8(vec![1; PLAN_STEPS * n]) }),
    ]
    .into_iter()
    .map(|(k, t)| (k.to_string(), t))
    .collect();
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
    let metadata: BTreeMap<String, String> = [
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
    write_frame(path, &tensors, &metadata, &FrameLimits::default())?;
    Ok(())
}
