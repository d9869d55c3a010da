//! `cadet bench`: runs the seeds (in parallel across cores), aggregates,
//! measures the audit cost, and prints or writes the report.

use std::io::IsTerminal;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow};
use cadet_core::bench::experiments::{BenchConfig, FigureData, SeedOutput, aggregate, best_correction, run_seed};
use cadet_core::bench::mock_planner::{MockPlanner, PlannerVariant};
use cadet_core::bench::report::{BenchReport, Timing};
use cadet_core::bench::spurgen::{SpurGenConfig, generate};
use cadet_core::method::influence::audit_frame;
use cadet_report::bench_figures::{BENCH_FIGURES, bench_figures};
use cadet_report::bench_tables::{bench_markdown, bench_tables};
use cadet_report::table::Table;

use super::{StdoutError, write_stdout};
use crate::output::write_all;
use crate::settings::{BenchSettings, Format};

pub fn run(settings: &BenchSettings) -> anyhow::Result<()> {
    let started = Instant::now();
    let progress = !settings.quiet && std::io::stderr().is_terminal();
    let outputs = run_seeds(&settings.config, progress)?;
    let mut report = aggregate(&settings.config, &outputs)?;
    let agents_audited: usize = outputs.iter().map(|o| o.agents_audited).sum();
    let audit_ns_per_agent = measure_audit_ns_per_agent(&settings.config);
    let total_s = started.elapsed().as_secs_f64();
    report.timing = Some(Timing { agents_audited, audit_ns_per_agent, total_s, threads: worker_count(settings.config.seeds()) });
    let tables = bench_tables(&report);
    let printed = match settings.format {
        Format::Json => serde_json::to_string_pretty(&report)? + "\n",
        Format::Markdown => bench_markdown(&tables),
    };
    match write_stdout(&printed) {
        // The files of --out are still wanted when the reader of stdout left.
        Ok(()) | Err(StdoutError::Closed) => {}
        Err(e) => return Err(e.into()),
    }
    if let Some(dir) = &settings.out {
        let first = outputs.first().ok_or_else(|| anyhow!("no seed ran"))?;
        let mut data = first.figures.clone();
        // The largest correction is chosen over all seeds.
        data.largest = best_correction(&outputs).and_then(|o| o.figures.largest.clone());
        write_out(dir, &report, &tables, &data)?;
        if !settings.quiet {
            let none = if data.largest.is_none() { " (no largest_correction.svg: no scene qualifies)" } else { "" };
            eprintln!("cadet bench: wrote tables.md, bench.json, {} CSV tables and figures{none} to {}", tables.len(), dir.display());
        }
    }
    Ok(())
}

fn worker_count(seeds: usize) -> usize {
    std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get).min(seeds).max(1)
}

/// Runs every seed; workers take seeds in order and results are put back in
/// seed order, so the report does not depend on scheduling.
fn run_seeds(config: &BenchConfig, progress: bool) -> anyhow::Result<Vec<SeedOutput>> {
    let seeds = config.seed_list();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let mut slots: Vec<Option<anyhow::Result<SeedOutput>>> = (0..seeds.len()).map(|_| None).collect();
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..worker_count(seeds.len()))
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let k = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&seed) = seeds.get(k) else { break };
                        let result = run_seed(config, seed).with_context(|| format!("seed {seed}"));
                        let finished = done.fetch_add(1, Ordering::Relaxed) + 1;
                        if progress {
                            eprint!("\rcadet bench: seed {finished}/{} done", seeds.len());
                        }
                        mine.push((k, result));
                    }
                    mine
                })
            })
            .collect();
        for handle in handles {
            if let Ok(results) = handle.join() {
                for (k, r) in results {
                    slots[k] = Some(r);
                }
            }
        }
    });
    if progress {
        eprintln!();
    }
    slots
        .into_iter()
        .enumerate()
        .map(|(k, slot)| slot.unwrap_or_else(|| Err(anyhow!("seed {} did not finish (worker panicked)", seeds[k]))))
        .collect()
}

/// Cost of the audit per agent, all ablation passes included: the median
/// over repeats of auditing the first seed's clean scene set with the default
/// planner (one batched call per scene, rho for every agent).
fn measure_audit_ns_per_agent(config: &BenchConfig) -> f64 {
    let scenes = generate(&SpurGenConfig::clean(config.scenes(), config.seed_base()));
    let planner = MockPlanner::new(PlannerVariant::Default);
    // The prior as the bench ran it (`--reach`).
    let physics = config.physics();
    let agents: usize = scenes.iter().map(|s| s.perceived.len()).sum();
    let mut samples: Vec<Duration> = (0..15)
        .map(|_| {
            let start = Instant::now();
            let mut checksum = 0.0;
            for s in &scenes {
                if let Ok(frame) = audit_frame(&planner, s, &physics) {
                    checksum += frame.agents.iter().map(|a| a.influence + a.physics.rho).sum::<f64>();
                }
            }
            std::hint::black_box(checksum);
            start.elapsed()
        })
        .collect();
    samples.sort();
    samples[samples.len() / 2].as_nanos() as f64 / agents.max(1) as f64
}

/// Writes the run's files into `dir` as one set ([`write_all`]): a failure
/// leaves the earlier run's files as they were, never a mix of two runs.
/// A figure this run has no data for (`largest_correction.svg` when no
/// scene qualifies) is removed afterwards, so it cannot show another run.
fn write_out(dir: &Path, report: &BenchReport, tables: &[Table], data: &FigureData) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut files = vec![
        (dir.join("tables.md"), bench_markdown(tables).into_bytes()),
        (dir.join("bench.json"), (serde_json::to_string_pretty(report)? + "\n").into_bytes()),
    ];
    files.extend(tables.iter().map(|t| (dir.join(format!("{}.csv", t.name)), t.csv().into_bytes())));
    let figures = bench_figures(report, data);
    files.extend(figures.iter().map(|f| (dir.join(&f.name), f.svg.clone().into_bytes())));
    write_all(&files)?;
    for name in BENCH_FIGURES {
        let path = dir.join(name);
        if !figures.iter().any(|f| f.name == *name) && path.is_file() {
            std::fs::remove_file(&path).with_context(|| format!("removing the earlier run's {}", path.display()))?;
        }
    }
    Ok(())
}
