//! summary.md: the paper's real-planner tables from a summary.

use std::fmt::Write as _;
use std::path::PathBuf;

use cadet_core::AuditParams;
use cadet_core::openloop::OpenLoopMetrics;
use cadet_core::record::Summary;

pub fn markdown(s: &Summary, params: &AuditParams, rejected: &[(PathBuf, String)]) -> String {
    let mut md = String::from("# CADET audit\n\n");
    let _ = writeln!(
        md,
        "{} frames, {} agents; theta {}, rho_lo {}, rho_hi {}, lambda {}.\n",
        s.frames,
        s.agents,
        params.theta(),
        params.rho_lo(),
        params.rho_hi(),
        params.lambda()
    );
    md += "## Per-agent influence (relative plan change when one agent is ablated)\n\n| Quantity | Value |\n| --- | --- |\n";
    let _ = writeln!(md, "| Causal agents (rho >= {}), n = {} | {:.4} |", params.rho_hi(), s.n_causal, s.influence_causal);
    let _ = writeln!(md, "| Spurious agents (rho < {}), n = {} | {:.4} |", params.rho_lo(), s.n_spurious, s.influence_spurious);
    let _ = writeln!(md, "| Causal-to-spurious ratio | {} |", s.influence_ratio.map_or("—".into(), |r| format!("**{r:.2}**")));
    let _ = writeln!(md, "| Most influential spurious agent per frame (mean) | {:.4} |\n", s.max_spurious_influence_per_frame);

    md += "## Test-time deconfounding\n\n";
    md += "CSI-rho deletes the agents with rho < rho_lo on top of each variant's mask (an upper bound on the true effect: \
           real frames carry no ground-truth irrelevance label).\n\n";
    let variants: [(&str, f64, f64, Option<OpenLoopMetrics>); 3] = [
        ("base", s.csi_rho.base, 0.0, s.open_loop.map(|o| o.base)),
        ("+ influence-TCM", s.csi_rho.influence_tcm, s.flags_per_frame.influence_only, s.open_loop.map(|o| o.influence_tcm)),
        ("+ PCR-TCM", s.csi_rho.pcr_tcm, s.flags_per_frame.pcr, s.open_loop.map(|o| o.pcr_tcm)),
    ];
    for (convention, title) in [("stp3", "ST-P3 / SparseDrive / VAD convention (average up to t)"), ("uniad", "UniAD convention (at t)")] {
        let _ = writeln!(
            md,
            "### {title}\n\n| Variant | L2 1s | L2 2s | L2 3s | L2 avg | Col. avg (%) | CSI-rho | flags / frame |\n| --- | --- | --- | --- | --- | --- | --- | --- |"
        );
        for (name, csi, flags, ol) in &variants {
            let cells = ol.map_or_else(
                || "— | — | — | — | —".to_string(),
                |o| {
                    let h = if convention == "stp3" { o.stp3 } else { o.uniad };
                    format!("{:.3} | {:.3} | {:.3} | {:.3} | {:.2}", h.l2_1s, h.l2_2s, h.l2_3s, h.l2_avg, 100.0 * h.col_avg)
                },
            );
            let _ = writeln!(md, "| {name} | {cells} | {csi:.4} | {flags:.2} |");
        }
        md.push('\n');
    }
    if s.open_loop.is_none() {
        md += "No frame carries `gt_plan`, so there are no open-loop metrics.\n\n";
    }

    let i = &s.internal;
    md += "## What TCM changes inside the planner (functional sensitivity)\n\n| Group | n | Before TCM | After TCM |\n| --- | --- | --- | --- |\n";
    let _ = writeln!(md, "| Flagged (PCR) | {} | {:.4} | masked |", i.n_flagged, i.flagged_before);
    let after = |v: Option<f64>| v.map_or_else(|| "not measured (--no-internal)".to_string(), |v| format!("{v:.4}"));
    let _ = writeln!(md, "| Causal (rho >= rho_hi) | {} | {:.4} | {} |", i.n_causal, i.causal_before, after(i.causal_after));
    let _ = writeln!(
        md,
        "| Spurious region (rho < rho_lo, unflagged) | {} | {:.4} | {} |\n",
        i.n_spurious_region,
        i.spurious_region_before,
        after(i.spurious_region_after)
    );

    md += "## Cost\n\n| Quantity | Value |\n| --- | --- |\n";
    let ms = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{v:.3} ms"));
    let _ = writeln!(md, "| Audit per frame: ablation, TCM and probes (two batched calls) | {} |", ms(s.audit_ms_per_frame));
    let _ = writeln!(md, "| One plan call (batch 1) | {} |", ms(s.plan_ms_single));
    if let (Some(a), Some(p)) = (s.audit_ms_per_frame, s.plan_ms_single)
        && p > 0.0
    {
        let _ = writeln!(md, "| Audit / one plan call | {:.2}x |", a / p);
    }
    let _ = writeln!(md, "| Internal-effect diagnostic per frame (one more call where PCR flagged) | {} |", ms(s.internal_ms_per_frame));
    if !rejected.is_empty() {
        let _ = writeln!(md, "\n## Frames not audited ({})\n", rejected.len());
        for (path, why) in rejected {
            let _ = writeln!(md, "- `{}`: {why}", path.display());
        }
    }
    md
}
