//! The paper's tables, rendered from the bench JSON as Markdown (for people)
//! and CSV (for tools). Every number shown is read from the report; a key
//! that is missing is an error naming the key.

use std::fmt::Write as _;

use anyhow::{Context, anyhow};
use serde_json::Value;

/// One cell: text, or a number with its standard deviation over seeds.
#[derive(Debug, Clone)]
pub enum Cell {
    Text(String),
    Num { mean: f64, sd: Option<f64>, digits: usize },
    Missing,
}

/// A table with a file stem, a title and a caption.
#[derive(Debug, Clone)]
pub struct Table {
    pub name: &'static str,
    pub title: &'static str,
    pub caption: String,
    pub headers: Vec<&'static str>,
    pub rows: Vec<Vec<Cell>>,
}

impl Table {
    fn markdown(&self) -> String {
        let mut s = format!(
            "## {}\n\n{}\n\n| {} |\n|{}\n",
            self.title,
            self.caption,
            self.headers.join(" | "),
            " --- |".repeat(self.headers.len())
        );
        for row in &self.rows {
            let cells: Vec<String> = row
                .iter()
                .map(|c| match c {
                    Cell::Text(t) => t.clone(),
                    Cell::Num { mean, sd: Some(sd), digits } if *sd > 0.0 => format!("{mean:.digits$} ± {sd:.digits$}"),
                    Cell::Num { mean, digits, .. } => format!("{mean:.digits$}"),
                    Cell::Missing => "—".into(),
                })
                .collect();
            let _ = writeln!(s, "| {} |", cells.join(" | "));
        }
        s.push('\n');
        s
    }

    /// CSV with a `<header>_sd` column after every numeric column.
    pub fn csv(&self) -> String {
        let numeric: Vec<bool> =
            (0..self.headers.len()).map(|j| self.rows.iter().any(|r| matches!(r.get(j), Some(Cell::Num { .. })))).collect();
        let mut header = Vec::new();
        for (h, &num) in self.headers.iter().zip(&numeric) {
            let h = csv_name(h);
            if num {
                header.push(h.clone());
                header.push(format!("{h}_sd"));
            } else {
                header.push(h);
            }
        }
        let mut s = header.join(",") + "\n";
        for row in &self.rows {
            let mut fields = Vec::new();
            for (c, &num) in row.iter().zip(&numeric) {
                match c {
                    Cell::Text(t) => fields.push(csv_escape(t)),
                    Cell::Num { mean, sd, .. } => {
                        fields.push(format!("{mean}"));
                        fields.push(sd.map_or(String::new(), |v| format!("{v}")));
                    }
                    Cell::Missing => {
                        fields.push(String::new());
                        if num {
                            fields.push(String::new());
                        }
                    }
                }
                if num && matches!(c, Cell::Text(_)) {
                    fields.push(String::new());
                }
            }
            s += &(fields.join(",") + "\n");
        }
        s
    }
}

fn csv_name(header: &str) -> String {
    header
        .to_lowercase()
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '.' { c } else { '_' })
        .collect::<String>()
        .trim_matches('_')
        .to_string()
}

fn csv_escape(text: &str) -> String {
    if text.contains([',', '"', '\n']) { format!("\"{}\"", text.replace('"', "\"\"")) } else { text.to_string() }
}

pub fn markdown(tables: &[Table]) -> String {
    let mut s = String::from("# CADET bench: SpurGen results\n\n");
    for t in tables {
        s += &t.markdown();
    }
    s
}

fn get<'a>(v: &'a Value, path: &str) -> anyhow::Result<&'a Value> {
    path.split('.').try_fold(v, |node, key| node.get(key).ok_or_else(|| anyhow!("bench report has no key `{path}`")))
}

fn num(v: &Value, key: &str, digits: usize) -> anyhow::Result<Cell> {
    let value = get(v, key)?;
    if value.is_null() {
        return Ok(Cell::Missing);
    }
    let mean = value.as_f64().with_context(|| format!("`{key}` is not a number"))?;
    let (parent, leaf) = key.rsplit_once('.').map_or((None, key), |(p, l)| (Some(p), l));
    let sd_key = parent.map_or_else(|| format!("{leaf}_sd"), |p| format!("{p}.{leaf}_sd"));
    let sd = get(v, &sd_key).ok().and_then(Value::as_f64);
    Ok(Cell::Num { mean, sd, digits })
}

fn text(v: &Value, key: &str) -> anyhow::Result<Cell> {
    Ok(Cell::Text(get(v, key)?.as_str().with_context(|| format!("`{key}` is not text"))?.to_string()))
}

fn rows<'a>(v: &'a Value, key: &str) -> anyhow::Result<&'a Vec<Value>> {
    get(v, key)?.as_array().with_context(|| format!("`{key}` is not a list"))
}

/// Every table of the report, in the paper's order.
pub fn tables(bench: &Value) -> anyhow::Result<Vec<Table>> {
    let seeds = get(bench, "config.seeds")?.as_u64().unwrap_or(0);
    let seed_base = get(bench, "config.seed_base")?.as_u64().unwrap_or(0);
    let scenes = get(bench, "config.scenes")?.as_u64().unwrap_or(0);
    let over = format!("Mean ± sd over {seeds} seeds (seed-base {seed_base}), {scenes} scenes per seed.");
    let mut out = Vec::new();

    let env = |k: &str| get(bench, &format!("composition.environments.{k}")).ok().and_then(Value::as_f64).unwrap_or(0.0);
    out.push(Table {
        name: "composition",
        title: "Table I — SpurGen composition",
        caption: format!(
            "{:.0} scenes ({:.0}/{:.0}/{:.0} sunny/rain/night), {:.0} agents of which {:.0} spurious by construction. Default planner, clean. {over}",
            get(bench, "composition.scenes")?.as_f64().unwrap_or(0.0),
            env("sunny"),
            env("rain"),
            env("night"),
            get(bench, "composition.agents")?.as_f64().unwrap_or(0.0),
            get(bench, "composition.spurious")?.as_f64().unwrap_or(0.0),
        ),
        headers: vec!["Category", "Role", "Count", "Mean rho", "Mean I~"],
        rows: rows(bench, "composition.categories")?
            .iter()
            .map(|r| Ok(vec![text(r, "name")?, text(r, "role")?, num(r, "count", 1)?, num(r, "mean_rho", 3)?, num(r, "mean_influence", 3)?]))
            .collect::<anyhow::Result<_>>()?,
    });

    out.push(Table {
        name: "controlled",
        title: "Table II — Method comparison on SpurGen",
        caption: format!(
            "Flag precision / recall / F1 against construction ground truth (default planner), and F1 under perception noise sigma. {over}"
        ),
        headers: vec!["Method", "P", "R", "F1", "F1 σ=0.5", "F1 σ=1.0", "F1 σ=1.5"],
        rows: rows(bench, "controlled.methods")?
            .iter()
            .map(|r| {
                Ok(vec![
                    text(r, "name")?,
                    num(r, "clean.precision", 3)?,
                    num(r, "clean.recall", 3)?,
                    num(r, "clean.f1", 3)?,
                    noise_cell(r, "0.5")?,
                    noise_cell(r, "1.0")?,
                    noise_cell(r, "1.5")?,
                ])
            })
            .collect::<anyhow::Result<_>>()?,
    });

    out.push(Table {
        name: "probe",
        title: "Table III — Probe design (default planner)",
        caption: format!("CSI-rho selects its targets with rho, so the physics-only mask scores exactly 1 by construction; CSI-gt and CSI-ins are decoupled. Masked % is the share of queries suppressed. {over}"),
        headers: vec!["Module", "CSI-rho", "CSI-gt", "CSI-ins", "Masked %"],
        rows: rows(bench, "probe.modules")?
            .iter()
            .map(|r| Ok(vec![text(r, "name")?, num(r, "csi_rho", 3)?, num(r, "csi_gt", 3)?, num(r, "csi_ins", 3)?, num(r, "masked_pct", 1)?]))
            .collect::<anyhow::Result<_>>()?,
    });

    let mut matrix_rows = Vec::new();
    for p in rows(bench, "matrix.planners")? {
        for m in rows(p, "modules")? {
            matrix_rows.push(vec![
                text(p, "name")?,
                text(m, "name")?,
                num(m, "flag_f1", 3)?,
                num(m, "csi_ins", 3)?,
                num(m, "csi_rho", 3)?,
                num(m, "cri", 3)?,
                num(m, "ccs", 4)?,
                num(m, "masked_pct", 1)?,
            ]);
        }
    }
    out.push(Table {
        name: "matrix",
        title: "Table IV — Planner × module matrix",
        caption: format!(
            "Every module masks through the same TCM operator on the same frozen planner; they differ only in what they flag. {over}"
        ),
        headers: vec!["Planner", "Module", "Flag F1", "CSI-ins", "CSI-rho", "CRI", "CCS", "Masked %"],
        rows: matrix_rows,
    });

    out.push(Table {
        name: "ablation",
        title: "Table V — Signal-fusion ablation",
        caption: format!(
            "{} labelled agents per population (causal, global-spurious, local-spurious, benign) with controlled signal profiles. {over}",
            get(bench, "ablation.agents_per_population")?.as_f64().unwrap_or(0.0)
        ),
        headers: vec!["Configuration", "Prec.", "Rec.", "F1", "Rec. glob.", "Rec. loc."],
        rows: rows(bench, "ablation.configs")?
            .iter()
            .map(|r| {
                Ok(vec![
                    text(r, "name")?,
                    num(r, "precision", 3)?,
                    num(r, "recall", 3)?,
                    num(r, "f1", 3)?,
                    num(r, "recall_global", 3)?,
                    num(r, "recall_local", 3)?,
                ])
            })
            .collect::<anyhow::Result<_>>()?,
    });

    let mut sweep_rows = Vec::new();
    for param in ["theta", "rho_hi", "lambda"] {
        for r in rows(bench, &format!("sensitivity.{param}"))? {
            sweep_rows.push(vec![
                Cell::Text(param.into()),
                num(r, "value", 2)?,
                num(r, "precision", 3)?,
                num(r, "recall", 3)?,
                num(r, "f1", 3)?,
            ]);
        }
    }
    out.push(Table {
        name: "sensitivity",
        title: "Figure 5 data — Parameter sensitivity of PCR",
        caption: format!("PCR flag quality as one parameter moves around the defaults (re-threshold, no re-ablation). {over}"),
        headers: vec!["Parameter", "Value", "P", "R", "F1"],
        rows: sweep_rows,
    });

    let mut tcm_rows = vec![
        vec![Cell::Text("CSI-ins, no module (clean)".into()), num(bench, "tcm.csi_ins_base", 3)?],
        vec![Cell::Text("CSI-ins, PCR + TCM (clean)".into()), num(bench, "tcm.csi_ins_tcm", 3)?],
        vec![Cell::Text("inserted objects flagged".into()), num(bench, "tcm.inserted_flag_rate", 3)?],
    ];
    for r in rows(bench, "tcm.noise")? {
        let sigma = get(r, "noise")?.as_f64().unwrap_or(0.0);
        tcm_rows.push(vec![Cell::Text(format!("CSI-ins, no module (σ={sigma:.1})")), num(r, "csi_ins_base", 3)?]);
        tcm_rows.push(vec![Cell::Text(format!("CSI-ins, PCR + TCM (σ={sigma:.1})")), num(r, "csi_ins_tcm", 3)?]);
    }
    let largest = get(bench, "tcm.largest_correction")?;
    tcm_rows.push(vec![Cell::Text("largest correction: base progress (m)".into()), num(largest, "base_m", 1)?]);
    tcm_rows.push(vec![Cell::Text("largest correction: TCM progress (m)".into()), num(largest, "tcm_m", 1)?]);
    out.push(Table {
        name: "tcm",
        title: "TCM efficacy (default planner)",
        caption: format!(
            "The largest correction is the scene (seed {}, scene {}) where masking PCR's flags, all spurious by construction, moves the plan furthest without reaching an in-corridor agent. {over}",
            get(largest, "seed")?,
            get(largest, "scene")?
        ),
        headers: vec!["Quantity", "Value"],
        rows: tcm_rows,
    });

    out.push(Table {
        name: "removal",
        title: "Removal operators (PCR flags, default planner)",
        caption: format!("The same PCR flags masked by each operator. A substitute that still looks like something the planner responds to (the mean query, a prototype) is not removal; the mock planners ignore the all-zero query, so there zero equals null. {over}"),
        headers: vec!["Operator", "CSI-ins", "CSI-gt", "CRI", "CCS"],
        rows: rows(bench, "removal.operators")?
            .iter()
            .map(|r| Ok(vec![text(r, "name")?, num(r, "csi_ins", 3)?, num(r, "csi_gt", 3)?, num(r, "cri", 3)?, num(r, "ccs", 4)?]))
            .collect::<anyhow::Result<_>>()?,
    });

    if let Ok(t) = get(bench, "timing") {
        out.push(Table {
            name: "timing",
            title: "Timing",
            caption: "Wall-clock figures of this run on this machine (they vary run to run).".into(),
            headers: vec!["Quantity", "Value"],
            rows: vec![
                vec![Cell::Text("agents audited".into()), num(t, "agents_audited", 0)?],
                vec![Cell::Text("audit cost per agent, all ablation passes (ns, median)".into()), num(t, "audit_ns_per_agent", 1)?],
                vec![Cell::Text("whole run (s)".into()), num(t, "total_s", 2)?],
            ],
        });
    }
    Ok(out)
}

fn noise_cell(row: &Value, level: &str) -> anyhow::Result<Cell> {
    let nf = get(row, "noise_f1")?;
    let mean = nf.get(level).and_then(Value::as_f64).with_context(|| format!("noise_f1 has no level {level}"))?;
    let sd = nf.get(format!("{level}_sd")).and_then(Value::as_f64);
    Ok(Cell::Num { mean, sd, digits: 3 })
}
