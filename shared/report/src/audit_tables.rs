//! The real-planner tables of a summary (paper Tables nusc and nusc2, the
//! internal effect of Sec. VI-F, and the audit's cost): summary.md of
//! `cadet audit` and of the server's runs, and the browser's summary panel.

use cadet_core::AuditParams;
use cadet_core::method::tcm::RemovalOperator;
use cadet_core::openloop::{HorizonMetrics, OpenLoopMetrics};
use cadet_core::record::Summary;

use crate::table::{Block, Cell, Document, Table};

/// summary.md as a document: every table of the summary, under the headings
/// the paper's sections give them, and the frames that were not audited.
pub fn summary_document(s: &Summary, params: &AuditParams) -> Document {
    let mut doc = Document::default();
    doc.push(Block::Heading { level: 1, text: String::from("CADET audit") });
    let skipped = if s.agents_skipped > 0 {
        format!(" ({} below the minimum detection score {}: in the scene, not audited)", s.agents_skipped, s.min_score)
    } else {
        String::new()
    };
    let dictionary = s.dictionary.map_or_else(String::new, |d| {
        format!(" ({} prototypes, k-means over {} of the set's {} agent queries)", d.prototypes, d.queries, d.queries_offered)
    });
    doc.push(Block::Paragraph(format!(
        "{}, {}{skipped}; theta {}, rho_lo {}, rho_hi {}, lambda {}; sigma {} ({}); minimum raw influence {} m{}; {}; TCM removal {} — {}{dictionary}.",
        crate::table::counted(s.frames, "frame"),
        crate::table::counted(s.agents, "agent"),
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
    doc.push(Block::Paragraph(open_loop_scope(s)));
    for convention in [Convention::Stp3, Convention::Uniad] {
        doc.push(Block::Table { level: 3, table: masking_table(s, convention) });
    }
    if let Some(table) = collision_table(s) {
        doc.push(Block::Table { level: 3, table });
    }
    doc.push(Block::Table { level: 2, table: internal_table(s) });
    doc.push(Block::Table { level: 2, table: cost_table(s) });
    let rejected = &s.frames_not_audited;
    if !rejected.is_empty() {
        doc.push(Block::Heading { level: 2, text: format!("Frames not audited ({})", rejected.len()) });
        doc.push(Block::List(rejected.iter().map(|r| format!("`{}`: {}", r.file, r.reason)).collect()));
    }
    doc
}

/// The summary's tables alone (the browser's summary panel).
pub fn summary_tables(s: &Summary, params: &AuditParams) -> Vec<Table> {
    summary_document(s, params).tables().cloned().collect()
}

fn influence_table(s: &Summary, params: &AuditParams) -> Table {
    Table::new("influence", "Per-agent influence (relative plan change when one agent is ablated)", "", &["Quantity", "Value"]).rows(vec![
        vec![Cell::text(format!("Causal agents (rho >= {}), n = {}", params.rho_hi(), s.n_causal)), Cell::opt(s.influence_causal, 4)],
        vec![Cell::text(format!("Spurious agents (rho < {}), n = {}", params.rho_lo(), s.n_spurious)), Cell::opt(s.influence_spurious, 4)],
        vec![Cell::text("Causal-to-spurious ratio"), s.influence_ratio.map_or(Cell::Missing, |r| Cell::num(r, 2).strong())],
        vec![Cell::text("Most influential spurious agent per frame (mean)"), Cell::num(s.max_spurious_influence_per_frame, 4)],
    ])
}

/// Which frames the open-loop columns are over, and what they are.
fn open_loop_scope(s: &Summary) -> String {
    let left_out = match s.open_loop_frames_incomplete {
        0 => String::new(),
        n => format!(
            " {n} frame{} with a logged trajectory left out: a step invalid, or the log or the plan ending, before 3 s \
             (SparseDrive skips incomplete frames), or a timestep that does not divide 1 s.",
            if n == 1 { "" } else { "s" }
        ),
    };
    if s.open_loop.is_none() {
        let why = if s.open_loop_frames_incomplete == 0 { "No frame carries `gt_plan`" } else { "No frame has a complete logged 3 s" };
        return format!("{why}, so there are no open-loop metrics.{left_out}");
    }
    let conventions = "The conventions differ in how steps are aggregated over time; collision is SparseDrive's box test \
                       in both (ST-P3, UniAD and VAD rasterise occupancy, so their published collision rates are not \
                       directly comparable).";
    if s.open_loop_frames == 0 {
        return format!("Open-loop metrics of a run from before CADET recorded the frames they are over. {conventions}");
    }
    let collision = match (s.open_loop_collision_frames, s.open_loop_frames) {
        (0, _) => String::from("no frame carries `gt_future_boxes`, so there are no collision rates"),
        (1, 1) => String::from("collision over the same frame"),
        (c, n) if c == n => String::from("collision over the same frames"),
        (c, _) => format!("collision over the {c} of them with `gt_future_boxes`"),
    };
    format!("Open-loop L2 over {}, {collision}.{left_out} {conventions}", crate::table::counted(s.open_loop_frames, "frame"))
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
        Convention::Stp3 => ("stp3", "Average up to t (the ST-P3 aggregation, as SparseDrive and VAD report)"),
        Convention::Uniad => ("uniad", "At t (the UniAD aggregation)"),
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
                    row.push(Cell::opt(h.col_avg.map(|c| 100.0 * c), 2));
                }
                None => row.extend(std::iter::repeat_n(Cell::Missing, 5)),
            }
            row.extend([Cell::num(*csi, 4), Cell::num(*flags, 2)]);
            row
        })
        .collect();
    Table::new(name, title, "", &["Variant", "L2 1s", "L2 2s", "L2 3s", "L2 avg", "Col. avg (%)", "CSI-rho", "flags / frame"]).rows(rows)
}

/// Collision at each horizon, in both conventions (the masking tables give
/// the average only, as the paper's table does).
fn collision_table(s: &Summary) -> Option<Table> {
    let o = s.open_loop?;
    o.base.stp3.col_avg?;
    let pct = |v: Option<f64>| Cell::opt(v.map(|c| 100.0 * c), 2);
    let rows = [("base", o.base), ("+ influence-TCM", o.influence_tcm), ("+ PCR-TCM", o.pcr_tcm)]
        .into_iter()
        .flat_map(|(variant, m)| {
            [("average up to t", m.stp3), ("at t", m.uniad)].map(|(aggregation, h)| {
                vec![Cell::text(variant), Cell::text(aggregation), pct(h.col_1s), pct(h.col_2s), pct(h.col_3s), pct(h.col_avg)]
            })
        })
        .collect();
    Some(Table::new("collision", "Collision per horizon (%)", "", &["Variant", "Aggregation", "1s", "2s", "3s", "avg"]).rows(rows))
}

fn internal_table(s: &Summary) -> Table {
    let i = &s.internal;
    // After TCM is measured only in frames where PCR flagged something.
    let unmeasured = if s.internal_ms_per_frame.is_some() { "none in a frame with a PCR flag" } else { "not measured (--no-internal)" };
    let after = |v: Option<f64>| v.map_or_else(|| Cell::text(unmeasured), |v| Cell::num(v, 4));
    let count = |n: usize| Cell::num(n as f64, 0);
    Table::new("internal", "What TCM changes inside the planner (functional sensitivity)", "", &["Group", "n", "Before TCM", "After TCM"])
        .rows(vec![
            vec![Cell::text("Flagged (PCR)"), count(i.n_flagged), Cell::opt(i.flagged_before, 4), Cell::text("masked")],
            vec![Cell::text("Causal (rho >= rho_hi)"), count(i.n_causal), Cell::opt(i.causal_before, 4), after(i.causal_after)],
            vec![
                Cell::text("Spurious region (rho < rho_lo, unflagged)"),
                count(i.n_spurious_region),
                Cell::opt(i.spurious_region_before, 4),
                after(i.spurious_region_after),
            ],
        ])
}

fn cost_table(s: &Summary) -> Table {
    let ms = |v: Option<f64>| Cell::opt(v, 3).with_suffix(" ms");
    // A substituting operator plans each masked set that removes an agent
    // in a batch-1 call of its own (one per prototype), beside the batched ones.
    let substitution = match s.removal {
        RemovalOperator::Null => "",
        RemovalOperator::Prototype => ", and a batch-1 call per prototype and masked set",
        RemovalOperator::Zero | RemovalOperator::Mean => ", and a batch-1 call per masked set",
    };
    let mut rows = vec![
        vec![
            Cell::text(format!("Audit per frame: ablation, TCM and probes (at most two batched calls{substitution})")),
            ms(s.audit_ms_per_frame),
        ],
        vec![Cell::text("One plan call (batch 1)"), ms(s.plan_ms_single)],
    ];
    if let (Some(a), Some(p)) = (s.audit_ms_per_frame, s.plan_ms_single)
        && p > 0.0
    {
        rows.push(vec![Cell::text("Audit / one plan call"), Cell::num(a / p, 2).with_suffix("x")]);
    }
    rows.push(vec![
        Cell::text(format!("Internal-effect diagnostic per frame (one more call where PCR flagged{substitution})")),
        ms(s.internal_ms_per_frame),
    ]);
    Table::new("cost", "Cost", "", &["Quantity", "Value"]).rows(rows)
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use cadet_core::record::{CsiRho, FlagsPerFrame, Internal, NotAudited};
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    fn summary() -> Summary {
        Summary {
            frames: 2,
            frames_not_audited: Vec::new(),
            agents: 6,
            min_score: 0.25,
            agents_skipped: 0,
            stability: cadet_core::method::stability::StabilityMode::Class,
            min_influence_m: 0.0,
            reach: cadet_core::method::physics::Reach::Speed,
            removal: cadet_core::method::tcm::RemovalOperator::Null,
            dictionary: None,
            sigma_by_class: std::collections::BTreeMap::new(),
            influence_causal: Some(0.2),
            influence_spurious: Some(0.05),
            influence_ratio: Some(4.0),
            max_spurious_influence_per_frame: 0.1,
            flags_per_frame: FlagsPerFrame { pcr: 1.0, influence_only: 1.5 },
            csi_rho: CsiRho { base: 0.9, influence_tcm: 0.95, pcr_tcm: 0.99 },
            open_loop: None,
            open_loop_frames: 0,
            open_loop_collision_frames: 0,
            open_loop_frames_incomplete: 0,
            internal: Internal {
                flagged_before: Some(0.3),
                causal_before: Some(0.2),
                causal_after: None,
                spurious_region_before: Some(0.01),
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
        let rejected = vec![NotAudited { file: "x.safetensors".into(), reason: "bad".into() }];
        let md = summary_document(&Summary { frames_not_audited: rejected, ..summary() }, &AuditParams::default()).markdown();
        assert!(md.starts_with(
            "# CADET audit\n\n2 frames, 6 agents; theta 0.5, rho_lo 0.2, rho_hi 0.6, lambda 1; sigma class (per class: the spread of the class's mean influence across environments); \
             minimum raw influence 0 m (every audited agent scored, as in the paper); speed-following reach: corridor max(60 m, v*3 s + v^2/(2*3.4 m/s^2)), T_max max(4 s, 3 s + v/(2*3.4 m/s^2)); \
             TCM removal mask — drop the agent: key-padding mask, it leaves attention (the removal operator).\n\n"
        ));
        assert!(md.contains("| Causal agents (rho >= 0.6), n = 2 | 0.2000 |\n"));
        let skipped = Summary { agents_skipped: 2, ..summary() };
        assert!(summary_document(&skipped, &AuditParams::default()).markdown().starts_with(
            "# CADET audit\n\n2 frames, 6 agents (2 below the minimum detection score 0.25: in the scene, not audited); theta 0.5"
        ));
        assert!(md.contains("| Causal-to-spurious ratio | **4.00** |\n"));
        assert!(md.contains("| + PCR-TCM | — | — | — | — | — | 0.9900 | 1.00 |\n"));
        assert!(md.contains("No frame carries `gt_plan`, so there are no open-loop metrics.\n\n### Average up to t"));
        assert!(md.contains("| Causal (rho >= rho_hi) | 2 | 0.2000 | not measured (--no-internal) |\n"));
        assert!(md.contains(
            "| Audit / one plan call | 4.00x |\n| Internal-effect diagnostic per frame (one more call where PCR flagged) | — |\n"
        ));
        assert!(md.ends_with("\n## Frames not audited (1)\n\n- `x.safetensors`: bad\n"));
        // A substituting operator's own calls are named in the cost.
        let dictionary = Some(cadet_core::record::DictionaryInfo { prototypes: 4, queries: 4096, queries_offered: 4500 });
        let prototype = Summary { removal: RemovalOperator::Prototype, dictionary, ..summary() };
        let md = summary_document(&prototype, &AuditParams::default()).markdown();
        assert!(
            md.contains("context prototypes (backdoor-style) (4 prototypes, k-means over 4096 of the set's 4500 agent queries)."),
            "{md}"
        );
        assert!(
            md.contains(
                "| Audit per frame: ablation, TCM and probes (at most two batched calls, and a batch-1 call per prototype and masked set) |"
            ),
            "{md}"
        );
        assert!(md.contains("TCM removal prototype — average the plans over a k-means dictionary"), "{md}");
        let names: Vec<String> = summary_tables(&summary(), &AuditParams::default()).into_iter().map(|t| t.name).collect();
        assert_eq!(names, ["influence", "stp3", "uniad", "internal", "cost"]);
    }

    #[test]
    fn the_open_loop_tables_say_which_frames_they_are_over_and_give_collision_per_horizon() {
        use cadet_core::openloop::{HorizonMetrics, OpenLoopMetrics};
        use cadet_core::record::OpenLoopVariants;
        let h = HorizonMetrics {
            l2_1s: 0.4,
            l2_2s: 0.8,
            l2_3s: 1.4,
            l2_avg: 0.866_666,
            col_1s: Some(0.0),
            col_2s: Some(0.25),
            col_3s: Some(0.5),
            col_avg: Some(0.25),
        };
        let m = OpenLoopMetrics { stp3: h, uniad: HorizonMetrics { col_3s: Some(1.0), ..h } };
        let with = Summary {
            open_loop: Some(OpenLoopVariants { base: m, influence_tcm: m, pcr_tcm: m }),
            open_loop_frames: 4,
            open_loop_collision_frames: 3,
            open_loop_frames_incomplete: 1,
            internal_ms_per_frame: Some(1.0),
            ..summary()
        };
        let md = summary_document(&with, &AuditParams::default()).markdown();
        assert!(md.contains(
            "Open-loop L2 over 4 frames, collision over the 3 of them with `gt_future_boxes`. 1 frame with a logged trajectory left out"
        ));
        assert!(md.contains("collision is SparseDrive's box test in both"));
        assert!(md.contains("| base | 0.400 | 0.800 | 1.400 | 0.867 | 25.00 | 0.9000 | 0.00 |\n"), "{md}");
        assert!(md.contains("| + PCR-TCM | at t | 0.00 | 25.00 | 100.00 | 25.00 |\n"), "{md}");
        // The diagnostic ran, but no frame with a PCR flag had a causal agent.
        assert!(md.contains("| Causal (rho >= rho_hi) | 2 | 0.2000 | none in a frame with a PCR flag |\n"), "{md}");
        let names: Vec<String> = summary_tables(&with, &AuditParams::default()).into_iter().map(|t| t.name).collect();
        assert_eq!(names, ["influence", "stp3", "uniad", "collision", "internal", "cost"]);
        // Without future boxes: L2 only, and no collision table.
        let no_boxes = |h: HorizonMetrics| HorizonMetrics { col_1s: None, col_2s: None, col_3s: None, col_avg: None, ..h };
        let m = OpenLoopMetrics { stp3: no_boxes(h), uniad: no_boxes(h) };
        let l2_only = Summary {
            open_loop: Some(OpenLoopVariants { base: m, influence_tcm: m, pcr_tcm: m }),
            open_loop_collision_frames: 0,
            open_loop_frames_incomplete: 0,
            ..with
        };
        let md = summary_document(&l2_only, &AuditParams::default()).markdown();
        assert!(
            md.contains("Open-loop L2 over 4 frames, no frame carries `gt_future_boxes`, so there are no collision rates. The"),
            "{md}"
        );
        assert!(md.contains("| base | 0.400 | 0.800 | 1.400 | 0.867 | — | 0.9000 | 0.00 |\n"), "{md}");
        assert!(!md.contains("Collision per horizon"));
        let incomplete = Summary { open_loop: None, open_loop_frames: 0, open_loop_frames_incomplete: 2, ..summary() };
        assert!(
            summary_document(&incomplete, &AuditParams::default()).markdown().contains(
                "No frame has a complete logged 3 s, so there are no open-loop metrics. 2 frames with a logged trajectory left out"
            )
        );
    }
}
