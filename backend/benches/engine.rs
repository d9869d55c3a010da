//! Criterion benchmarks of the ONNX engine on the SparseDrive-shaped fixture
//! head: one plan call, the whole per-frame audit (both batched calls), and
//! the naive audit with one call per row, for N = 10, 50, 200, 900 agents.
//!
//! Needs the ONNX Runtime library (`scripts/setup.sh`).

#![allow(clippy::expect_used)] // a benchmark that cannot set up should fail loudly

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use cadet_core::method::pcr::score;
use cadet_core::method::physics::PhysicsParams;
use cadet_core::method::pipeline::{internal_effect, stage_one, stage_two};
use cadet_core::method::stability::Stability;
use cadet_core::method::tcm::{Masking, RemovalOperator, Substitutes};
use cadet_core::planner::{Fill, Planner, RemovalBatch};
use cadet_core::scene::{AgentState, EgoState};
use cadet_core::{AuditParams, MinScore};
use cadet_server::engine::OnnxPlanner;
use cadet_server::frames::{Contents, Frame, Tensor, Values};
use cadet_server::settings::{Device, EngineSettings};
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};

fn head() -> OnnxPlanner {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/sparsedrive_head.onnx");
    OnnxPlanner::load(&path, &EngineSettings { ort_library: None, intra_threads: 1, device: Device::Cpu })
        .expect("load the fixture head (run scripts/setup.sh)")
}

/// A deterministic pseudo-random value in [-1, 1).
fn noise(k: usize) -> f32 {
    let x = (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(17) >> 40;
    (x as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
}

fn tensor(shape: &[usize], seed: usize) -> Tensor {
    let len = shape.iter().product();
    Tensor { shape: shape.to_vec(), values: Values::F32((0..len).map(|k| noise(seed * 1_000_003 + k)).collect()) }
}

/// A SparseDrive-shaped frame with `n` agents spread around the ego.
pub fn synthetic_frame(n: usize) -> Frame {
    let agents: Vec<AgentState> = (0..n)
        .map(|i| AgentState {
            x_m: 40.0 * f64::from(noise(3 * i)),
            y_m: 15.0 * f64::from(noise(3 * i + 1)),
            length_m: 4.5,
            width_m: 1.9,
            yaw_rad: 0.0,
            vx_mps: 5.0 * f64::from(noise(3 * i + 2)),
            vy_mps: 0.0,
            confidence: 0.9,
            class_weight: 0.9,
        })
        .collect();
    let mut anchors = Vec::with_capacity(n * 11);
    for a in &agents {
        anchors.extend([a.x_m as f32, a.y_m as f32, 0.8, 0.6, 1.5, 0.5, 0.0, 1.0, a.vx_mps as f32, 0.0, 0.0]);
    }
    let mut inputs = BTreeMap::new();
    inputs.insert("agent_features".into(), tensor(&[n, 256], 1));
    inputs.insert("agent_anchors".into(), Tensor { shape: vec![n, 11], values: Values::F32(anchors) });
    inputs.insert("agent_classification".into(), tensor(&[n, 10], 2));
    inputs.insert("ego_features".into(), tensor(&[256, 8, 22], 3));
    inputs.insert("map_features".into(), tensor(&[10, 256], 4));
    inputs.insert("map_anchor_embed".into(), tensor(&[10, 256], 5));
    inputs.insert("command".into(), Tensor { shape: vec![3], values: Values::F32(vec![0.0, 0.0, 1.0]) });
    Frame {
        path: PathBuf::from(format!("synthetic-{n}")),
        contents: Contents::of(format!("synthetic-{n}").as_bytes()),
        frame_id: format!("synthetic-{n}"),
        environment: "day-clear".into(),
        class_names: vec!["car".into()],
        timestep_s: 0.5,
        plan_is_delta: None,
        ego: EgoState { vx_mps: 10.0, vy_mps: 0.0 },
        class_index: vec![0; n],
        agents,
        inputs,
        truth: None,
        metadata: HashMap::new(),
    }
}

fn engine(c: &mut Criterion) {
    let planner = head();
    let params = AuditParams::default();
    let physics = PhysicsParams::default();
    let substitutes = Substitutes { dim: 0, mean: Vec::new(), prototypes: Vec::new() };
    let masking = Masking { operator: RemovalOperator::Null, substitutes: &substitutes };
    let mut group = c.benchmark_group("engine");
    group.sample_size(20);
    for n in [10usize, 50, 200, 900] {
        let frame = synthetic_frame(n);
        let mut single = RemovalBatch::new(n);
        single.push_with(Fill::Drop, |_| false);
        group
            .bench_with_input(BenchmarkId::new("plan-single", n), &n, |b, _| b.iter(|| planner.plan_batch(&frame, &single).expect("plan")));
        group.bench_with_input(BenchmarkId::new("audit-batched", n), &n, |b, _| {
            b.iter(|| {
                let mut first = stage_one(&planner, &frame, &physics, &params, MinScore::ALL, Some(&masking)).expect("stage one");
                let mut audits = vec![first.audit];
                score(&mut audits, &params, &Stability::none(1));
                first.audit = audits.remove(0);
                stage_two(&planner, &frame, &first, &params, &masking).expect("stage two")
            });
        });
        group.bench_with_input(BenchmarkId::new("internal-effect", n), &n, |b, _| {
            let mut first = stage_one(&planner, &frame, &physics, &params, MinScore::ALL, Some(&masking)).expect("stage one");
            let mut audits = vec![first.audit];
            score(&mut audits, &params, &Stability::none(1));
            first.audit = audits.remove(0);
            let mut record = stage_two(&planner, &frame, &first, &params, &masking).expect("stage two");
            b.iter(|| internal_effect(&planner, &frame, &first, &mut record, &masking).expect("internal"));
        });
        if n <= 200 {
            // The same rows, one forward pass each.
            let ablation = RemovalBatch::ablation(n);
            group.bench_with_input(BenchmarkId::new("audit-one-call-per-row", n), &n, |b, _| {
                b.iter(|| {
                    for row in 0..2 * ablation.rows() + 4 {
                        let r = row % ablation.rows();
                        let mut one = RemovalBatch::new(n);
                        one.push_row(ablation.removed(r), Fill::Drop);
                        planner.plan_batch(&frame, &one).expect("plan");
                    }
                });
            });
        }
    }
    group.finish();
}

criterion_group!(benches, engine);
criterion_main!(benches);
