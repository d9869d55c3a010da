use cadet_core::experiments::{BenchConfig, aggregate, run_seed};
fn main() {
    let cfg = BenchConfig::new(5, std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(0), 400, cadet_core::AuditParams::default(), cadet_core::tcm::RemovalOperator::Null).unwrap();
    let outs: Vec<_> = cfg.seed_list().iter().map(|&s| run_seed(&cfg, s).unwrap()).collect();
    println!("{}", serde_json::to_string_pretty(&aggregate(&cfg, &outs)).unwrap());
}
