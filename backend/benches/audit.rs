//! Criterion benchmarks: the audit's cost per agent (all ablation passes
//! included) and the whole default `cadet bench` computation.

#![allow(clippy::expect_used)] // a benchmark that cannot set up should fail loudly

use cadet_core::AuditParams;
use cadet_core::bench::experiments::{BenchConfig, aggregate, run_seed};
use cadet_core::bench::mock_planner::{MockPlanner, PlannerVariant};
use cadet_core::bench::spurgen::{SpurGenConfig, generate};
use cadet_core::method::influence::audit_frame;
use cadet_core::method::physics::PhysicsParams;
use cadet_core::method::tcm::RemovalOperator;
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};

fn audit_per_agent(c: &mut Criterion) {
    let scenes = generate(&SpurGenConfig::clean(400, 0));
    let agents: usize = scenes.iter().map(|s| s.perceived.len()).sum();
    let physics = PhysicsParams::default();
    let mut group = c.benchmark_group("audit");
    // Throughput in elements = agents, so criterion reports time per agent.
    group.throughput(Throughput::Elements(agents as u64));
    for variant in [PlannerVariant::Default, PlannerVariant::Strong] {
        let planner = MockPlanner::new(variant);
        group.bench_function(BenchmarkId::new("400-scenes", variant.name()), |b| {
            b.iter(|| scenes.iter().map(|s| audit_frame(&planner, s, &physics).map_or(0, |f| f.agents.len())).sum::<usize>());
        });
    }
    group.finish();
}

fn whole_bench(c: &mut Criterion) {
    let cfg = BenchConfig::new(5, 0, 400, AuditParams::default(), RemovalOperator::Null).expect("valid defaults");
    let mut group = c.benchmark_group("bench");
    group.sample_size(10);
    group.bench_function("default-5-seeds-one-thread", |b| {
        b.iter(|| {
            let outputs: Vec<_> = cfg.seed_list().iter().filter_map(|&s| run_seed(&cfg, s).ok()).collect();
            aggregate(&cfg, &outputs)
        });
    });
    group.finish();
}

criterion_group!(benches, audit_per_agent, whole_bench);
criterion_main!(benches);
