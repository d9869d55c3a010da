//! `cadet frames inspect | validate | synth`.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use cadet_core::bench::mock_planner::{MockPlanner, PlannerVariant};
use cadet_core::bench::spurgen::{Category, PLAN_DT_S, PLAN_STEPS, SpurGenConfig, SpurScene, generate};
use cadet_core::planner::{Fill, Planner, RemovalBatch};
use safetensors::Dtype;
use safetensors::tensor::TensorView;

use crate::frames::{Frame, FrameLimits, list_frames, read_frame};

/// A readable summary of one frame file.
pub fn inspect(path: &Path) -> anyhow::Result<String> {
    let frame = read_frame(path, &FrameLimits::default())?;
    Ok(describe(&frame))
}

fn describe(f: &Frame) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{}", f.path.display());
    let _ = writeln!(s, "  frame_id     {}", f.frame_id);
    let _ = writeln!(s, "  environment  {}", f.environment);
    let _ = writeln!(s, "  agents       {}", f.agents.len());
    let _ = writeln!(s, "  ego velocity ({:.2}, {:.2}) m/s", f.ego.vx_mps, f.ego.vy_mps);
    let _ = writeln!(s, "  timestep     {} s{}", f.timestep_s, f.plan_is_delta.map_or(String::new(), |d| format!(", plan_is_delta={d}")));
    let mut counts: Vec<(String, usize)> = f.class_names.iter().map(|c| (c.clone(), 0)).collect();
    for &c in &f.class_index {
        counts[c].1 += 1;
    }
    let classes: Vec<String> = counts.iter().filter(|(_, n)| *n > 0).map(|(c, n)| format!("{c} {n}")).collect();
    let _ = writeln!(s, "  classes      {}", classes.join(", "));
    let in_corridor = f.agents.iter().filter(|a| a.y_m.abs() - 0.5 * a.width_m < 2.0 && a.x_m > 0.0).count();
    let _ = writeln!(s, "  in corridor  {in_corridor} agents ahead within |y| <= 2 m");
    let (lo, hi) = f.agents.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), a| (lo.min(a.confidence), hi.max(a.confidence)));
    let _ = writeln!(s, "  scores       {lo:.2} .. {hi:.2}");
    let _ = writeln!(s, "  model inputs");
    for (name, t) in &f.inputs {
        let _ = writeln!(s, "    {name:<22} {} {:?}", t.values.dtype_name(), t.shape);
    }
    match &f.truth {
        Some(t) => {
            let boxes: usize = t.future_boxes.iter().map(Vec::len).sum();
            let _ = writeln!(s, "  ground truth gt_plan {} steps, {} future boxes", t.gt_plan.len(), boxes);
        }
        None => {
            let _ = writeln!(s, "  ground truth none (no open-loop metrics)");
        }
    }
    s
}

/// Validates every file; returns (report text, number of invalid files).
pub fn validate(paths: &[PathBuf]) -> anyhow::Result<(String, usize)> {
    let files = list_frames(paths).context("listing frame files")?;
    if files.is_empty() {
        bail!("no frame files found in {}", paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "));
    }
    let mut report = String::new();
    let mut invalid = 0;
    for file in &files {
        match read_frame(file, &FrameLimits::default()) {
            Ok(frame) => {
                let _ = writeln!(report, "ok       {} ({} agents)", file.display(), frame.agents.len());
            }
            Err(e) => {
                invalid += 1;
                let _ = writeln!(report, "INVALID  {}", file.display());
                for p in &e.problems {
                    let _ = writeln!(report, "         - {p}");
                }
            }
        }
    }
    let _ = writeln!(report, "{} of {} files valid", files.len() - invalid, files.len());
    Ok((report, invalid))
}

/// Feature layout of synthetic frames' `agent_features` (the planted
/// fixture head reads the same layout).
pub const SYNTH_FEATURES: [&str; 16] = [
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
            cadet_core::bench::spurgen::Role::Causal => "causal",
            cadet_core::bench::spurgen::Role::Benign => "benign",
            cadet_core::bench::spurgen::Role::Spurious => "spurious",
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
    let tmp = path.with_extension("safetensors.tmp");
    safetensors::serialize_to_file(views, Some(metadata), &tmp).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
