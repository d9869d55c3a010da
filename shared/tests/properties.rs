//! Invariants of the method, as property tests over random scenes and
//! parameters.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a test that cannot set up should fail loudly

use cadet_core::AuditParams;
use cadet_core::bench::experiments::{BenchConfig, run_seed};
use cadet_core::bench::mock_planner::{MockPlanner, PlannerVariant};
use cadet_core::bench::probe::{Flagged, probe_module};
use cadet_core::bench::session::audit_set;
use cadet_core::bench::spurgen::{SpurGenConfig, generate, generate_scene, with_inserted_object};
use cadet_core::method::criteria::{Criterion, flags};
use cadet_core::method::influence::audit_frame;
use cadet_core::method::pcr::pcr_score;
use cadet_core::method::physics::{PhysicsParams, Reach, prior};
use cadet_core::method::stability::StabilityMode;
use cadet_core::method::tcm::{Masking, RemovalOperator, Substitutes};
use cadet_core::planner::{Fill, Planner, RemovalBatch};
use cadet_core::scene::{AgentState, EgoState};
use cadet_core::stats::ExactSum;
use proptest::prelude::*;
// In the browser (wasm-pack test), `#[test]` (proptest's too) is wasm-bindgen-test's.
#[cfg(target_arch = "wasm32")]
use wasm_bindgen_test::wasm_bindgen_test as test;
#[cfg(target_arch = "wasm32")]
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);

fn params() -> impl Strategy<Value = AuditParams> {
    (0.0..=1.0f64, 0.0..=1.0f64, 0.0..=1.0f64, 0.0..5.0f64).prop_map(|(theta, a, b, lambda)| {
        let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
        AuditParams::new(theta, lo, hi, lambda).unwrap()
    })
}

fn agent() -> impl Strategy<Value = AgentState> {
    (
        (-100.0..100.0f64, -30.0..30.0f64, 0.1..20.0f64, 0.1..5.0f64, -7.0..7.0f64),
        (-30.0..30.0f64, -30.0..30.0f64, -0.5..1.5f64, -0.5..1.5f64),
    )
        .prop_map(|((x, y, l, w, yaw), (vx, vy, c, omega))| AgentState {
            x_m: x,
            y_m: y,
            length_m: l,
            width_m: w,
            yaw_rad: yaw,
            vx_mps: vx,
            vy_mps: vy,
            confidence: c,
            class_weight: omega,
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn an_exact_sum_is_the_same_in_any_order(
        terms in prop::collection::vec((-1e3..1e3f64, -30..30i32).prop_map(|(m, e)| m * libm::pow(10.0, f64::from(e))), 0..60),
        keys in prop::collection::vec(any::<u64>(), 60),
    ) {
        let sum = |order: &[f64]| {
            let mut s = ExactSum::default();
            s.extend(order.iter().copied());
            s.value()
        };
        let mut shuffled: Vec<(u64, f64)> = keys.iter().copied().zip(terms.iter().copied()).collect();
        shuffled.sort_by_key(|(k, _)| *k);
        let shuffled: Vec<f64> = shuffled.into_iter().map(|(_, t)| t).collect();
        prop_assert_eq!(sum(&terms).to_bits(), sum(&shuffled).to_bits());
        // Two terms: their one rounded sum.
        if let [a, b] = terms[..] { prop_assert_eq!(sum(&terms), a + b); }
    }

    #[test]
    fn rho_and_its_terms_stay_in_range(a in agent(), vx in -5.0..30.0f64, vy in -3.0..3.0f64) {
        let t = prior(&PhysicsParams::default(), &EgoState { vx_mps: vx, vy_mps: vy }, &a);
        for v in [t.rho, t.path_relevance, t.urgency, t.class_weight, t.confidence] {
            prop_assert!((0.0..=1.0).contains(&v), "{t:?}");
        }
        if let Some(ttc) = t.ttc_s { prop_assert!(ttc >= 0.0 && ttc.is_finite()); }
    }

    #[test]
    fn the_closing_reach_only_adds_the_agents_the_ego_meets(a in agent(), vx in -5.0..40.0f64, vy in -3.0..3.0f64) {
        let ego = EgoState { vx_mps: vx, vy_mps: vy };
        let speed = prior(&PhysicsParams::default().with_reach(Reach::Speed), &ego, &a);
        let closing = prior(&PhysicsParams::default().with_reach(Reach::Closing), &ego, &a);
        // Lifting the look-ahead cap can only widen the corridor, and only
        // for an agent with a finite TTC; urgency is the same term.
        prop_assert!(closing.rho >= speed.rho, "{closing:?} < {speed:?}");
        prop_assert_eq!((closing.ttc_s, closing.urgency), (speed.ttc_s, speed.urgency));
        if closing.ttc_s.is_none() {
            prop_assert_eq!(closing, speed);
        }
    }

    #[test]
    fn gate_never_flags_a_plausible_agent(p in params(), i in 0.0..=1.0f64, rho in 0.0..=1.0f64, sigma in 0.0..=1.0f64) {
        let (score, protected) = pcr_score(&p, i, rho, sigma);
        prop_assert!((0.0..=1.0).contains(&score));
        if rho >= p.rho_hi() {
            prop_assert!(protected);
            prop_assert!(score <= p.theta(), "rho {rho} >= rho_hi {} but PCR {score} > theta", p.rho_hi());
        }
    }

    #[test]
    fn audited_scenes_respect_ranges_gate_and_tcm(
        seed in 0u64..10_000,
        noise in prop::sample::select(vec![0.0, 0.5, 1.5]),
        p in params(),
        mode in prop::sample::select(StabilityMode::ALL.to_vec()),
    ) {
        let scenes = generate(&SpurGenConfig::new(12, seed, noise).unwrap());
        let planner = MockPlanner::new(PlannerVariant::Default);
        let set = audit_set(&planner, scenes, &PhysicsParams::default(), &p, mode, seed).unwrap();
        for frame in &set.frames {
            let max_i = frame.agents.iter().map(|a| a.influence).fold(0.0, f64::max);
            prop_assert!(max_i == 0.0 || (max_i - 1.0).abs() < 1e-12, "normalised influence peaks at 1 per frame");
            for a in &frame.agents {
                for v in [a.influence, a.physics.rho, a.pcr, a.sigma] {
                    prop_assert!((0.0..=1.0).contains(&v));
                }
                prop_assert!(a.influence_raw_m >= 0.0);
                prop_assert_eq!(a.protected, a.physics.rho >= p.rho_hi());
                // TCM masks the flag set, which never contains a protected agent.
                prop_assert!(!(a.flagged && a.protected));
            }
        }
    }

    #[test]
    fn batched_ablation_equals_one_call_per_ablation(seed in 0u64..10_000, index in 0usize..400, variant in prop::sample::select(PlannerVariant::ALL.to_vec())) {
        let scene = generate_scene(seed, index);
        let planner = MockPlanner::new(variant);
        let n = scene.perceived.len();
        let batched = planner.plan_batch(&scene, &RemovalBatch::ablation(n)).unwrap();
        for row in 0..=n {
            let mut single = RemovalBatch::new(n);
            single.push_with(Fill::Drop, |j| row > 0 && j == row - 1);
            let alone = planner.plan_batch(&scene, &single).unwrap();
            prop_assert_eq!(batched.plan(row), alone.plan(0));
        }
    }
}

#[test]
fn physics_only_scores_csi_rho_exactly_one_on_every_planner() {
    let p = AuditParams::default();
    let physics = PhysicsParams::default();
    for seed in [0u64, 1, 1000] {
        let config = SpurGenConfig::clean(30, seed);
        let scenes = generate(&config);
        let plus: Vec<_> = scenes.iter().map(|s| with_inserted_object(s, &config)).collect();
        for variant in PlannerVariant::ALL {
            let planner = MockPlanner::new(variant);
            let set = audit_set(&planner, scenes.clone(), &physics, &p, StabilityMode::None, seed).unwrap();
            let plus_set = audit_set(&planner, plus.clone(), &physics, &p, StabilityMode::None, seed).unwrap();
            let mut queries = Vec::new();
            for s in &set.scenes {
                planner.queries(s, &mut queries);
            }
            let subs = Substitutes::fit(&queries, planner.query_dim(), 4, seed);
            for operator in RemovalOperator::ALL {
                let masking = Masking { operator, substitutes: &subs };
                let f = flags(Criterion::PhysicsOnly, &set.frames, &p, 3, 0);
                let fp = flags(Criterion::PhysicsOnly, &plus_set.frames, &p, 3, 0);
                let original = Flagged { set: &set, flags: &f };
                let s = probe_module(&planner, original, Flagged { set: &plus_set, flags: &fp }, None, &p, &masking).unwrap().scores();
                assert_eq!(s.csi_rho, 1.0, "{variant:?} {operator:?} seed {seed}");
            }
        }
    }
}

#[test]
fn same_seed_gives_byte_identical_json_and_other_seeds_differ() {
    let cfg = BenchConfig::new(1, 0, 45, AuditParams::default(), RemovalOperator::Null).unwrap();
    let a = serde_json::to_string(&run_seed(&cfg, 7).unwrap().report).unwrap();
    let b = serde_json::to_string(&run_seed(&cfg, 7).unwrap().report).unwrap();
    let c = serde_json::to_string(&run_seed(&cfg, 8).unwrap().report).unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
}

#[test]
fn audit_of_an_empty_scene_is_empty_not_a_panic() {
    let mut scene = generate_scene(0, 0);
    scene.perceived.clear();
    scene.truth.clear();
    let frame = audit_frame(&MockPlanner::new(PlannerVariant::Default), &scene, &PhysicsParams::default()).unwrap();
    assert!(frame.agents.is_empty());
    assert_eq!(frame.base_plan.len(), 6);
}
