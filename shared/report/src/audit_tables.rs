//! The real-planner tables of a summary (paper Tables nusc and nusc2, the
//! internal effect of Sec. VI-F, and the audit's cost): summary.md of
//! `cadet audit` and of the server's runs, and the browser's summary panel.

use cadet_core::AuditParams;
use cadet_core::openloop::{HorizonMetrics, OpenLoopMetrics};
use cadet_core::record::Summary;

use crate::table::{Block, Cell, Document, Table};

/// A frame that could not be audited: its name and why.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejected {
    pub name: String,
    pub reason: String,
}

/// summary.md as a document: every table of the summary, under the headings
/// the paper's sections give them, and the frames that were not audited.
pub fn summary_document(s: &Summary, params: &AuditParams, rejected: &[Rejected]) -> Document {
    let mut doc = Document::default();
    doc.push(Block::Heading { level: 1, text: String::from("CADET audit") });
    let skipped = if s.agents_skipped > 0 {
        format!(" ({} below the minimum detection score {}: in the scene, not audited)", s.agents_skipped, s.min_score)
    } else {
        String::new()
    };
    doc.push(Block::Paragraph(format!(
        "{} frames, {} agents{skipped}; theta {}, rho_lo {}, rho_hi {}, lambda {}; sigma {} ({}); minimum raw influence {} m{}; {}; TCM removal {} — {}.",
        s.frames,
        s.agents,
        params.theta(),
        params.rho_lo(),
        params.rho_hi(),
        params.lambda(),
        s.stability.name(),
        s.stability.description(),
        s.min_influence_m,
        if s.min_influence_m == 0.0 { " (every audited agent scored, as in the paper)" } else { "" },
        s.reach.describe(),
        s.removal.audit_name(),
        s.removal.description()
    )));
    doc.push(Block::Table { level: 2, table: influence_table(s, params) });
    doc.push(Block::Heading { level: 2, text: String::from("Test-time deconfounding") });
    doc.push(Block::Paragraph(String::from(
        "CSI-rho deletes the agents with rho < rho_lo on top of each variant's mask (an upper bound on the true effect: \
         real frames carry no ground-truth irrelevance label).",
    )));
    for convention in [Convention::Stp3, Convention::Uniad] {
        doc.push(Block::Table { level: 3, table: masking_table(s, convention) });
    }
    if s.open_loop.is_none() {
        doc.push(Block::Paragraph(String::from("No frame carries `gt_plan`, so there are no open-loop metrics.")));
    }
    doc.push(Block::Table { level: 2, table: internal_table(s) });
    doc.push(Block::Table { level: 2, table: cost_table(s) });
    if !rejected.is_empty() {
        doc.push(Block::Heading { level: 2, text: format!("Frames not audited ({})", rejected.len()) });
        doc.push(Block::List(rejected.iter().map(|r| format!("`{}`: {}", r.name, r.reason)).collect()));
    }
    doc
}

/// The summary's tables alone (the browser's summary panel).
pub fn summary_tables(s: &Summary, params: &AuditParams) -> Vec<Table> {
    summary_document(s, params, &[]).tables().cloned().collect()
}

fn influence_table(s: &Summary, params: &AuditParams) -> Table {
    Table::new("influence", "Per-agent influence (relative plan change when one agent is ablated)", "", &["Quantity", "Value"]).rows(vec![
        vec![Cell::text(format!("Causal agents (rho >= {}), n = {}", params.rho_hi(), s.n_causal)), Cell::num(s.influence_causal, 4)],
        vec![Cell::text(format!("Spurious agents (rho < {}), n = {}", params.rho_lo(), s.n_spurious)), Cell::num(s.influence_spurious, 4)],
        vec![Cell::text("Causal-to-spurious ratio"), s.influence_ratio.map_or(Cell::Missing, |r| Cell::num(r, 2).strong())],
        vec![Cell::text("Most influential spurious agent per frame (mean)"), Cell::num(s.max_spurious_influence_per_frame, 4)],
    ])
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Convention {
    Stp3,
    Uniad,
}

/// The three variants (base, influence-TCM, PCR-TCM) under one open-loop
/// convention, with CSI-rho and flags per frame.
fn masking_table(s: &Summary, convention: Convention) -> Table {
    let (name, title) = match convention {
        Convention::Stp3 => ("stp3", "ST-P3 / SparseDrive / VAD convention (average up to t)"),
        Convention::Uniad => ("uniad", "UniAD convention (at t)"),
    };
    let pick = |o: &OpenLoopMetrics| -> HorizonMetrics { if convention == Convention::Stp3 { o.stp3 } else { o.uniad } };
    let variants: [(&str, f64, f64, Option<OpenLoopMetrics>); 3] = [
        ("base", s.csi_rho.base, 0.0, s.open_loop.map(|o| o.base)),
        ("+ influence-TCM", s.csi_rho.influence_tcm, s.flags_per_frame.influence_only, s.open_loop.map(|o| o.influence_tcm)),
        ("+ PCR-TCM", s.csi_rho.pcr_tcm, s.flags_per_frame.pcr, s.open_loop.map(|o| o.pcr_tcm)),
    ];
    let rows = variants
        .iter()
        .map(|(variant, csi, flags, open_loop)| {
            let mut row = vec![Cell::text(*variant)];
            match open_loop.as_ref().map(pick) {
                Some(h) => {
                    row.extend([h.l2_1s, h.l2_2s, h.l2_3s, h.l2_avg].map(|v| Cell::num(v, 3)));
                    row.push(Cell::num(100.0 * h.col_avg, 2));
                }
                None => row.extend(std::iter::repeat_n(Cell::Missing, 5)),
            }
            row.extend([Cell::num(*csi, 4), Cell::num(*flags, 2)]);
            row
        })
        .collect();
    Table::new(name, title, "", &["Variant", "L2 1s", "L2 2s", "L2 3s", "L2 avg", "Col. avg (%)", "CSI-rho", "flags / frame"]).rows(rows)
}

fn internal_table(s: &Summary) -> Table {
    let i = &s.internal;
    let after = |v: Option<f64>| v.map_or_else(|| Cell::text("not measured (--no-internal)"), |v| Cell::num(v, 4));
    let count = |n: usize| Cell::num(n as f64, 0);
    Table::new("internal", "What TCM changes inside the planner (functional sensitivity)", "", &["Group", "n", "Before TCM", "After TCM"])
        .rows(vec![
            vec![Cell::text("Flagged (PCR)"), count(i.n_flagged), Cell::num(i.flagged_before, 4), Cell::text("masked")],
            vec![Cell::text("Causal (rho >= rho_hi)"), count(i.n_causal), Cell::num(i.causal_before, 4), after(i.causal_after)],
            vec![
                Cell::text("Spurious region (rho < rho_lo, unflagged)"),
                count(i.n_spurious_region),
                Cell::num(i.spurious_region_before, 4),
                after(i.spurious_region_after),
            ],
        ])
}

fn cost_table(s: &Summary) -> Table {
    let ms = |v: Option<f64>| Cell::opt(v, 3).with_suffix(" ms");
    let mut rows = vec![
        vec![Cell::text("Audit per frame: ablation, TCM and probes (two batched calls)"), ms(s.audit_ms_per_frame)],
        vec![Cell::text("One plan call (batch 1)"), ms(s.plan_ms_single)],
    ];
    if let (Some(a), Some(p)) = (s.audit_ms_per_frame, s.plan_ms_single)
        && p > 0.0
    {
        rows.push(vec![Cell::text("Audit / one plan call"), Cell::num(a / p, 2).with_suffix("x")]);
    }
    rows.push(vec![Cell::text("Internal-effect diagnostic per frame (one more call where PCR flagged)"), ms(s.internal_ms_per_frame)]);
    Table::new("cost", "Cost", "", &["Quantity", "Value"]).rows(rows)
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use cadet_core::record::{CsiRho, FlagsPerFrame, Internal};
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    fn summary() -> Summary {
        Summary {
            frames: 2,
            agents: 6,
            min_score: 0.25,
            agents_skipped: 0,
            stability: cadet_core::method::stability::StabilityMode::Class,
            min_influence_m: 0.0,
            reach: cadet_core::method::physics::Reach::Speed,
            removal: cadet_core::method::tcm::RemovalOperator::Null,
            sigma_by_class: std::collections::BTreeMap::new(),
            influence_causal: 0.2,
            influence_spurious: 0.05,
            influence_ratio: Some(4.0),
            max_spurious_influence_per_frame: 0.1,
            flags_per_frame: FlagsPerFrame { pcr: 1.0, influence_only: 1.5 },
            csi_rho: CsiRho { base: 0.9, influence_tcm: 0.95, pcr_tcm: 0.99 },
            open_loop: None,
            internal: Internal {
                flagged_before: 0.3,
                causal_before: 0.2,
                causal_after: None,
                spurious_region_before: 0.01,
                spurious_region_after: None,
                n_flagged: 2,
                n_causal: 2,
                n_spurious_region: 3,
            },
            audit_ms_per_frame: Some(2.0),
            plan_ms_single: Some(0.5),
            internal_ms_per_frame: None,
            n_causal: 2,
            n_spurious: 4,
        }
    }

    #[test]
    fn summary_markdown_reads_as_the_papers_tables() {
        let md = summary_document(&summary(), &AuditParams::default(), &[Rejected { name: "x.safetensors".into(), reason: "bad".into() }])
            .markdown();
        assert!(md.starts_with(
            "# CADET audit\n\n2 frames, 6 agents; theta 0.5, rho_lo 0.2, rho_hi 0.6, lambda 1; sigma class (per class: the spread of the class's mean influence across environments); \
             minimum raw influence 0 m (every audited agent scored, as in the paper); speed-following reach: corridor max(60 m, v*3 s + v^2/(2*3.4 m/s^2)), T_max max(4 s, 3 s + v/(2*3.4 m/s^2)); \
             TCM removal mask — drop the agent: key-padding mask, it leaves attention (the removal operator).\n\n"
        ));
        assert!(md.contains("| Causal agents (rho >= 0.6), n = 2 | 0.2000 |\n"));
        let skipped = Summary { agents_skipped: 2, ..summary() };
        assert!(summary_document(&skipped, &AuditParams::default(), &[]).markdown().starts_with(
            "# CADET audit\n\n2 frames, 6 agents (2 below the minimum detection score 0.25: in the scene, not audited); theta 0.5"
        ));
        assert!(md.contains("| Causal-to-spurious ratio | **4.00** |\n"));
        assert!(md.contains("| + PCR-TCM | — | — | — | — | — | 0.9900 | 1.00 |\n"));
        assert!(md.contains("No frame carries `gt_plan`, so there are no open-loop metrics.\n\n## What TCM changes"));
        assert!(md.contains("| Causal (rho >= rho_hi) | 2 | 0.2000 | not measured (--no-internal) |\n"));
        assert!(md.contains(
            "| Audit / one plan call | 4.00x |\n| Internal-effect diagnostic per frame (one more call where PCR flagged) | — |\n"
        ));
        assert!(md.ends_with("\n## Frames not audited (1)\n\n- `x.safetensors`: bad\n"));
        let names: Vec<String> = summary_tables(&summary(), &AuditParams::default()).into_iter().map(|t| t.name).collect();
        assert_eq!(names, ["influence", "stp3", "uniad", "internal", "cost"]);
    }
}
