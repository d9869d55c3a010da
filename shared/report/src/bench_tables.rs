//! The paper's synthetic tables from the typed bench report, in the paper's
//! order: the tables of `cadet bench` (Markdown on stdout and in tables.md,
//! one CSV each) and of the browser's bench panel.

use cadet_core::bench::mock_planner::planner_constants;
use cadet_core::bench::paper::{PaperComparison, Relation, Unit};
use cadet_core::bench::report::{BenchReport, Stat};
use cadet_core::bench::spurgen::generator_constants;

use crate::table::{Block, Cell, Document, Table};

/// A number over seeds: mean ± sd, or "—" when undefined.
fn stat(s: Stat, digits: usize) -> Cell {
    if s.mean.is_nan() { Cell::Missing } else { Cell::stat(s.mean, s.sd, digits) }
}

/// Every table of the report, in the paper's order (the timing table last,
/// when the report has timing).
pub fn bench_tables(report: &BenchReport) -> Vec<Table> {
    let c = &report.config;
    let r = &report.results;
    let seeds = if c.seeds == 1 { String::from("One seed (no spread)") } else { format!("Mean ± sd over {} seeds", c.seeds) };
    let over = format!(
        "{seeds} (seed-base {}), {} scenes per seed; sigma {}; prior reach {}; minimum raw influence {} m.",
        c.seed_base, c.scenes, c.stability, c.reach, c.min_influence_m
    );
    let mut out = Vec::new();

    let comp = &r.composition;
    let env = |k: &str| comp.environments.0.get(k).map_or(0.0, |s| s.mean);
    // Scenes are dealt round-robin, so their counts are whole every seed;
    // agent counts vary by seed, and a mean of them is read with its sd.
    let count = |s: Stat| if s.sd.is_finite() && s.sd > 0.0 { format!("{:.1} ± {:.1}", s.mean, s.sd) } else { format!("{:.0}", s.mean) };
    out.push(
        Table::new(
            "composition",
            "Table I — SpurGen composition",
            format!(
                "{:.0} scenes ({:.0}/{:.0}/{:.0} sunny/rain/night), {} agents of which {} spurious by construction. Default planner, clean. {over}",
                comp.scenes.mean,
                env("sunny"),
                env("rain"),
                env("night"),
                count(comp.agents),
                count(comp.spurious),
            ),
            &["Category", "Role", "Count", "Mean rho", "Mean I~"],
        )
        .rows(
            comp.categories
                .iter()
                .map(|row| {
                    vec![Cell::text(row.name), Cell::text(row.role), stat(row.count, 1), stat(row.mean_rho, 3), stat(row.mean_influence, 3)]
                })
                .collect(),
        ),
    );

    let noise = |m: &cadet_core::bench::report::MethodRowStats, level: &str| m.noise_f1.0.get(level).map_or(Cell::Missing, |s| stat(*s, 3));
    out.push(
        Table::new(
            "controlled",
            "Table II — Method comparison on SpurGen",
            format!(
                "Flag precision / recall / F1 against construction ground truth (default planner), and F1 under perception noise sigma. {over}"
            ),
            &["Method", "P", "R", "F1", "F1 σ=0.5", "F1 σ=1.0", "F1 σ=1.5"],
        )
        .rows(
            r.controlled
                .methods
                .iter()
                .map(|m| {
                    vec![
                        Cell::text(m.name),
                        stat(m.clean.precision, 3),
                        stat(m.clean.recall, 3),
                        stat(m.clean.f1, 3),
                        noise(m, "0.5"),
                        noise(m, "1.0"),
                        noise(m, "1.5"),
                    ]
                })
                .collect(),
        ),
    );

    out.push(
        Table::new(
            "probe",
            "Table III — Probe design (default planner)",
            format!("CSI-rho selects its targets with rho, so the physics-only mask scores exactly 1 by construction; CSI-gt and CSI-ins are decoupled. Masked % is the share of queries suppressed. {over}"),
            &["Module", "CSI-rho", "CSI-gt", "CSI-ins", "Masked %"],
        )
        .rows(
            r.probe
                .modules
                .iter()
                .map(|m| vec![Cell::text(m.name), stat(m.csi_rho, 3), stat(m.csi_gt, 3), stat(m.csi_ins, 3), stat(m.masked_pct, 1)])
                .collect(),
        ),
    );

    let matrix_rows = r
        .matrix
        .planners
        .iter()
        .flat_map(|p| {
            p.modules.iter().map(|m| {
                vec![
                    Cell::text(p.name),
                    Cell::text(m.name),
                    m.flag_f1.map_or(Cell::Missing, |s| stat(s, 3)),
                    stat(m.csi_ins, 3),
                    stat(m.csi_rho, 3),
                    stat(m.cri, 3),
                    stat(m.ccs, 4),
                    stat(m.masked_pct, 1),
                ]
            })
        })
        .collect();
    out.push(
        Table::new(
            "matrix",
            "Table IV — Planner × module matrix",
            format!(
                "Every module masks through the same TCM operator on the same frozen planner; they differ only in what they flag. {over}"
            ),
            &["Planner", "Module", "Flag F1", "CSI-ins", "CSI-rho", "CRI", "CCS", "Masked %"],
        )
        .rows(matrix_rows),
    );

    out.push(
        Table::new(
            "ablation",
            "Table VII — Signal-fusion ablation",
            format!(
                "{} labelled agents per population (causal, global-spurious, local-spurious, benign) with controlled signal profiles: \
                 influence, rho and sigma drawn per population (the full PCR row uses that sigma), so no scene, prior reach or \
                 minimum raw influence enters. {seeds} (seed-base {}).",
                r.ablation.agents_per_population.mean, c.seed_base
            ),
            &["Configuration", "Prec.", "Rec.", "F1", "Rec. glob.", "Rec. loc."],
        )
        .rows(
            r.ablation
                .configs
                .iter()
                .map(|a| {
                    vec![
                        Cell::text(a.name),
                        stat(a.precision, 3),
                        stat(a.recall, 3),
                        stat(a.f1, 3),
                        stat(a.recall_global, 3),
                        stat(a.recall_local, 3),
                    ]
                })
                .collect(),
        ),
    );

    let s = &r.sensitivity;
    let sweep_rows = [("theta", &s.theta), ("rho_hi", &s.rho_hi), ("lambda", &s.lambda)]
        .into_iter()
        .flat_map(|(param, points)| {
            points.iter().map(move |p| vec![Cell::text(param), stat(p.value, 2), stat(p.precision, 3), stat(p.recall, 3), stat(p.f1, 3)])
        })
        .collect();
    out.push(
        Table::new(
            "sensitivity",
            "Figure 10 data — Parameter sensitivity of PCR",
            format!("PCR flag quality as one parameter moves around the defaults (re-threshold, no re-ablation). {over}"),
            &["Parameter", "Value", "P", "R", "F1"],
        )
        .rows(sweep_rows),
    );

    let tcm = &r.tcm;
    let mut tcm_rows = vec![
        vec![Cell::text("CSI-ins, no module (clean)"), stat(tcm.csi_ins_base, 3)],
        vec![Cell::text("CSI-ins, PCR + TCM (clean)"), stat(tcm.csi_ins_tcm, 3)],
        vec![Cell::text("inserted objects flagged"), stat(tcm.inserted_flag_rate, 3)],
        vec![Cell::text("inserted spurious objects (mailbox, sunny billboard) flagged"), stat(tcm.inserted_spurious_flag_rate, 3)],
    ];
    for row in &tcm.noise {
        let sigma = row.noise.mean;
        tcm_rows.push(vec![Cell::text(format!("CSI-ins, no module (σ={sigma:.1})")), stat(row.csi_ins_base, 3)]);
        tcm_rows.push(vec![Cell::text(format!("CSI-ins, PCR + TCM (σ={sigma:.1})")), stat(row.csi_ins_tcm, 3)]);
    }
    let largest = tcm.largest_correction;
    tcm_rows.push(vec![Cell::text("largest correction: base progress (m)"), largest.map_or(Cell::Missing, |c| Cell::num(c.base_m, 1))]);
    tcm_rows.push(vec![Cell::text("largest correction: TCM progress (m)"), largest.map_or(Cell::Missing, |c| Cell::num(c.tcm_m, 1))]);
    let largest_text = largest.map_or_else(
        || "No scene qualifies for the largest correction: in none are PCR's flags all spurious by construction with a TCM plan that reaches no in-corridor agent (or nothing is flagged), so it has no value and no figure.".to_string(),
        |c| format!("The largest correction is the scene (seed {}, scene {}) where masking PCR's flags, all spurious by construction, moves the plan furthest without reaching an in-corridor agent.", c.seed, c.scene),
    );
    out.push(Table::new("tcm", "TCM efficacy (default planner)", format!("{largest_text} {over}"), &["Quantity", "Value"]).rows(tcm_rows));

    out.push(
        Table::new(
            "removal",
            "Removal operators (PCR flags, default planner)",
            format!("The same PCR flags masked by each operator. A substitute that still looks like something the planner responds to (the mean query, a prototype) is not removal; the mock planners ignore the all-zero query, so there zero equals null. {over}"),
            &["Operator", "CSI-ins", "CSI-gt", "CRI", "CCS"],
        )
        .rows(
            r.removal
                .operators
                .iter()
                .map(|o| vec![Cell::text(o.name), stat(o.csi_ins, 3), stat(o.csi_gt, 3), stat(o.cri, 3), stat(o.ccs, 4)])
                .collect(),
        ),
    );

    out.push(
        Table::new(
            "stability",
            "Sigma modes (PCR flags, clean)",
            format!(
                "PCR's flags on each planner's clean set under each estimate of sigma: none (the paper's single-frame protocol), class (the spread of a class's mean influence across environments), rerender (beyond the paper: the spread of one query's influence when its scene is re-rendered in every environment, three ablation passes per scene). Mean sigma of the spurious agents and of the others. The other tables use sigma {}. {seeds} (seed-base {}), {} scenes per seed.",
                c.stability, c.seed_base, c.scenes
            ),
            &["Planner", "Sigma", "P", "R", "F1", "Mean σ spurious", "Mean σ others", "Masked %"],
        )
        .rows(
            r.stability
                .rows
                .iter()
                .map(|row| {
                    vec![
                        Cell::text(row.planner),
                        Cell::text(row.mode),
                        stat(row.precision, 3),
                        stat(row.recall, 3),
                        stat(row.f1, 3),
                        stat(row.mean_sigma_spurious, 3),
                        stat(row.mean_sigma_other, 3),
                        stat(row.masked_pct, 1),
                    ]
                })
                .collect(),
        ),
    );

    if let Some(paper) = &report.paper {
        out.push(paper_table(paper));
    }

    out.push(
        Table::new(
            "constants",
            "SpurGen's constants",
            "Every constant the generator, its probes, its perturbations and its mock planners use, with the paper's sentence it implements or why it was chosen (bench::spurgen::generator_constants, bench::mock_planner::planner_constants). None was chosen to make a claim pass.",
            &["Constant", "Value", "Reason"],
        )
        .rows(
            generator_constants()
                .into_iter()
                .chain(planner_constants())
                .map(|k| vec![Cell::text(k.name), Cell::text(k.value), Cell::text(k.reason)])
                .collect(),
        ),
    );

    if let Some(t) = &report.timing {
        out.push(
            Table::new(
                "timing",
                "Timing",
                "Wall-clock figures of this run on this machine (they vary run to run).",
                &["Quantity", "Value"],
            )
            .rows(vec![
                vec![Cell::text("agents audited"), Cell::num(t.agents_audited as f64, 0)],
                vec![Cell::text("audit cost per agent, all ablation passes (ns, median)"), Cell::num(t.audit_ns_per_agent, 1)],
                vec![Cell::text("whole run (s)"), Cell::num(t.total_s, 2)],
            ]),
        );
    }
    out
}

/// Every number the paper reports for its synthetic tables beside ours.
fn paper_table(paper: &PaperComparison) -> Table {
    let digits = |unit: Unit| match unit {
        Unit::Score => 3,
        Unit::Percent | Unit::Count | Unit::Metres => 1,
    };
    let compared = paper.rows.len() - paper.missing;
    Table::new(
        "paper",
        "Paper vs ours",
        format!(
            "Every number the paper reports for its synthetic tables and sweep figures ({}), ours as mean ± sd over seeds, and ours minus the paper's. {} of {compared} differences are beyond 2 sd + 0.05 (percent: 5 points; counts and metres: 5 % of the paper's value) and marked; a bound (≥) is marked only when ours is below it.{}",
            paper.source,
            paper.marked,
            if paper.missing > 0 { format!(" {} values have no number of ours.", paper.missing) } else { String::new() }
                + &if paper.departures.is_empty() {
                    String::from(" This run is at the paper's protocol.")
                } else {
                    format!(" This run departs from the paper's protocol in: {}; read the differences with that in mind.", paper.departures.join(", "))
                },
        ),
        &["Source", "Row", "Column", "Paper", "Ours", "Ours − paper", "Beyond"],
    )
    .rows(
        paper
            .rows
            .iter()
            .map(|r| {
                let d = digits(r.unit);
                let paper_value = match r.relation {
                    Relation::About => Cell::num(r.paper, d),
                    Relation::AtLeast => Cell::text(format!("≥ {:.d$}", r.paper)),
                };
                let ours = match (r.ours, r.ours_sd) {
                    (Some(m), Some(sd)) => Cell::stat(m, sd, d),
                    (Some(m), None) => Cell::num(m, d),
                    _ => Cell::Missing,
                };
                vec![
                    Cell::text(r.table.as_str()),
                    Cell::text(r.row.as_str()),
                    Cell::text(r.column.as_str()),
                    paper_value,
                    ours,
                    Cell::opt(r.difference, d),
                    Cell::text(if r.marked { "yes" } else { "" }),
                ]
            })
            .collect(),
    )
}

/// tables.md (and `cadet bench`'s stdout): a title and every table.
pub fn bench_markdown(tables: &[Table]) -> String {
    let mut doc = Document::default();
    doc.push(Block::Heading { level: 1, text: String::from("CADET bench: SpurGen results") });
    for table in tables {
        doc.push(Block::Table { level: 2, table: table.clone() });
    }
    // tables.md has always ended with a blank line after its last table.
    doc.markdown() + "\n"
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use cadet_core::AuditParams;
    use cadet_core::bench::experiments::{BenchConfig, bench_report};
    use cadet_core::method::tcm::RemovalOperator;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn every_table_carries_the_report_numbers() {
        let config = BenchConfig::new(2, 0, 30, AuditParams::default(), RemovalOperator::Null).unwrap();
        let report = bench_report(&config).unwrap();
        let tables = bench_tables(&report);
        let names: Vec<&str> = tables.iter().map(|t| t.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "composition",
                "controlled",
                "probe",
                "matrix",
                "ablation",
                "sensitivity",
                "tcm",
                "removal",
                "stability",
                "paper",
                "constants"
            ]
        );
        let controlled = &tables[1];
        let pcr = controlled.rows.iter().find(|r| r[0] == Cell::text("pcr")).unwrap();
        let f1 = report.results.controlled.methods.iter().find(|m| m.name == "pcr").unwrap().clean.f1;
        assert_eq!((pcr[3].value(), pcr[3].sd()), (Some(f1.mean), Some(f1.sd)));
        let matrix = &tables[3];
        assert_eq!(matrix.rows.len(), 4 * 7);
        assert_eq!(matrix.rows[0][2], Cell::Missing, "no module, no flag F1");
        assert!(controlled.caption.contains("over 2 seeds (seed-base 0), 30 scenes per seed"));
        // Paper vs ours: Table II's PCR F1 is the paper's 0.92 beside ours.
        let paper = tables.iter().find(|t| t.name == "paper").unwrap();
        let row = paper
            .rows
            .iter()
            .find(|r| r[0] == Cell::text("Table II") && r[1] == Cell::text("PCR (ours)") && r[2] == Cell::text("F1"))
            .unwrap();
        assert_eq!((row[3].value(), row[4].value(), row[4].sd()), (Some(0.92), Some(f1.mean), Some(f1.sd)));
        assert_eq!(row[5].value(), Some(f1.mean - 0.92));
        let md = bench_markdown(&tables);
        assert!(md.starts_with("# CADET bench: SpurGen results\n\n## Table I — SpurGen composition\n\n"));
        assert!(md.ends_with("|\n\n"));
    }
}
