//! Tables and the documents they sit in: built once from a typed report,
//! then written as Markdown (for people), CSV (for tools) or shown by the
//! browser's table view, so every surface shows the same cells.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

/// One cell: text, or a number (with its sd over seeds, when it has one).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Cell {
    Text(String),
    Num {
        value: f64,
        /// Sample sd over seeds; shown as `± sd` when positive.
        sd: Option<f64>,
        digits: usize,
        /// Written after the number (a unit such as ` ms`).
        suffix: String,
        /// The headline number of its table (bold).
        strong: bool,
    },
    /// No value: "—".
    Missing,
}

impl Cell {
    pub fn text(s: impl Into<String>) -> Self {
        Self::Text(s.into())
    }

    /// A number shown with `digits` decimals.
    pub fn num(value: f64, digits: usize) -> Self {
        Self::Num { value, sd: None, digits, suffix: String::new(), strong: false }
    }

    /// A mean and its sd over seeds; an undefined sd (one seed) is left out.
    pub fn stat(value: f64, sd: f64, digits: usize) -> Self {
        Self::Num { value, sd: sd.is_finite().then_some(sd), digits, suffix: String::new(), strong: false }
    }

    /// A number, or "—" without one.
    pub fn opt(value: Option<f64>, digits: usize) -> Self {
        value.map_or(Self::Missing, |v| Self::num(v, digits))
    }

    /// The same number with a unit after it.
    #[must_use]
    pub fn with_suffix(self, unit: &str) -> Self {
        match self {
            Self::Num { value, sd, digits, strong, .. } => Self::Num { value, sd, digits, suffix: unit.to_string(), strong },
            other => other,
        }
    }

    /// The same cell as its table's headline (bold).
    #[must_use]
    pub fn strong(self) -> Self {
        match self {
            Self::Num { value, sd, digits, suffix, .. } => Self::Num { value, sd, digits, suffix, strong: true },
            other => other,
        }
    }

    /// What the cell shows, without markup.
    pub fn shown(&self) -> String {
        match self {
            Self::Text(t) => t.clone(),
            Self::Num { value, sd: Some(sd), digits, suffix, .. } if *sd > 0.0 => {
                format!("{} ± {sd:.digits$}{suffix}", unsigned_zero(format!("{value:.digits$}")))
            }
            Self::Num { value, digits, suffix, .. } => format!("{}{suffix}", unsigned_zero(format!("{value:.digits$}"))),
            Self::Missing => String::from("—"),
        }
    }

    /// The number behind the cell, if it is one.
    pub fn value(&self) -> Option<f64> {
        match self {
            Self::Num { value, .. } => Some(*value),
            _ => None,
        }
    }

    pub fn sd(&self) -> Option<f64> {
        match self {
            Self::Num { sd, .. } => *sd,
            _ => None,
        }
    }

    pub fn is_strong(&self) -> bool {
        matches!(self, Self::Num { strong: true, .. })
    }

    fn markdown(&self) -> String {
        // A `|` in a cell would end it: Markdown tables escape it.
        let shown = self.shown().replace('|', "\\|");
        if self.is_strong() { format!("**{shown}**") } else { shown }
    }
}

/// A table: a file stem (`name`: CSV files, element ids), a title, a
/// caption (may be empty), column headers and rows of cells.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table {
    pub name: String,
    pub title: String,
    pub caption: String,
    pub headers: Vec<String>,
    pub rows: Vec<Vec<Cell>>,
}

impl Table {
    pub fn new(name: &str, title: &str, caption: impl Into<String>, headers: &[&str]) -> Self {
        Self {
            name: name.to_string(),
            title: title.to_string(),
            caption: caption.into(),
            headers: headers.iter().map(|h| (*h).to_string()).collect(),
            rows: Vec::new(),
        }
    }

    #[must_use]
    pub fn rows(mut self, rows: Vec<Vec<Cell>>) -> Self {
        self.rows = rows;
        self
    }

    /// Whether column `j` holds a number in any row (numbers align right,
    /// and CSV gives them an `_sd` column).
    pub fn numeric(&self, j: usize) -> bool {
        self.rows.iter().any(|r| matches!(r.get(j), Some(Cell::Num { .. })))
    }

    /// The table under a heading of `level` (`##` = 2), then its caption.
    fn markdown(&self, level: usize) -> String {
        let mut s = format!("{} {}\n\n", "#".repeat(level), self.title);
        if !self.caption.is_empty() {
            let _ = write!(s, "{}\n\n", self.caption);
        }
        let _ = write!(s, "| {} |\n|{}\n", self.headers.join(" | "), " --- |".repeat(self.headers.len()));
        for row in &self.rows {
            let cells: Vec<String> = row.iter().map(Cell::markdown).collect();
            let _ = writeln!(s, "| {} |", cells.join(" | "));
        }
        s
    }

    /// CSV: numbers at full precision, with a `<header>_sd` column after
    /// every numeric column; headers lower-cased to `a_b` words.
    pub fn csv(&self) -> String {
        let numeric: Vec<bool> = (0..self.headers.len()).map(|j| self.numeric(j)).collect();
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
            s += &(csv_fields(row, &numeric).join(",") + "\n");
        }
        s
    }
}

/// A row's CSV fields: a number and its sd, text as it is (with an empty sd
/// in a numeric column), nothing for a missing cell.
fn csv_fields(row: &[Cell], numeric: &[bool]) -> Vec<String> {
    let mut fields = Vec::new();
    for (c, &num) in row.iter().zip(numeric) {
        match c {
            Cell::Text(t) => fields.push(csv_escape(t)),
            Cell::Num { value, sd, .. } => {
                fields.push(format!("{value}"));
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
    fields
}

/// Several tables in one CSV: each table's own CSV with its name in a first
/// `table` column, a blank line between tables (the browser's export).
pub fn tables_csv(tables: &[Table]) -> String {
    let mut out = String::new();
    for t in tables {
        for (k, line) in t.csv().lines().enumerate() {
            let first = if k == 0 { "table" } else { t.name.as_str() };
            let _ = writeln!(out, "{},{line}", csv_escape(first));
        }
        out.push('\n');
    }
    out
}

/// A header as a CSV column name: lower case, symbols spelled out (`σ` →
/// `sigma`, `%` → `pct`, `−` → `minus`), every other run of characters
/// that are not letters, digits or `.` one `_` (`F1 σ=0.5` → `f1_sigma_0.5`).
fn csv_name(header: &str) -> String {
    let mut spelled = String::new();
    for c in header.to_lowercase().chars() {
        match c {
            'σ' => spelled.push_str(" sigma "),
            'ρ' => spelled.push_str(" rho "),
            'θ' => spelled.push_str(" theta "),
            'λ' => spelled.push_str(" lambda "),
            '%' => spelled.push_str(" pct "),
            '−' => spelled.push_str(" minus "),
            c if c.is_ascii_alphanumeric() || c == '.' => spelled.push(c),
            _ => spelled.push(' '),
        }
    }
    spelled.split_whitespace().collect::<Vec<_>>().join("_")
}

fn csv_escape(text: &str) -> String {
    if text.contains([',', '"', '\n']) { format!("\"{}\"", text.replace('"', "\"\"")) } else { text.to_string() }
}

/// A part of a document.
#[derive(Debug, Clone, PartialEq)]
pub enum Block {
    Heading {
        level: usize,
        text: String,
    },
    Paragraph(String),
    /// A table under its own heading of `level`.
    Table {
        level: usize,
        table: Table,
    },
    /// A bulleted list.
    List(Vec<String>),
}

/// A number rounded to zero shows as zero: "-0.0" (a difference of -0.001)
/// reads as a sign that means something.
fn unsigned_zero(shown: String) -> String {
    match shown.strip_prefix('-') {
        Some(rest) if rest.bytes().all(|b| b == b'0' || b == b'.') => rest.to_string(),
        _ => shown,
    }
}

/// A report document: blocks separated by blank lines.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Document {
    pub blocks: Vec<Block>,
}

impl Document {
    pub fn push(&mut self, block: Block) {
        self.blocks.push(block);
    }

    /// Markdown: each block, a blank line between two blocks, a newline at the end.
    pub fn markdown(&self) -> String {
        let parts: Vec<String> = self
            .blocks
            .iter()
            .map(|b| match b {
                Block::Heading { level, text } => format!("{} {text}\n", "#".repeat(*level)),
                Block::Paragraph(text) => format!("{text}\n"),
                Block::Table { level, table } => table.markdown(*level),
                Block::List(items) => items.iter().fold(String::new(), |mut s, i| {
                    let _ = writeln!(s, "- {i}");
                    s
                }),
            })
            .collect();
        parts.join("\n")
    }

    /// The document's tables, in order.
    pub fn tables(&self) -> impl Iterator<Item = &Table> {
        self.blocks.iter().filter_map(|b| match b {
            Block::Table { table, .. } => Some(table),
            _ => None,
        })
    }
}

/// Text from a frame file as a terminal, a Markdown page or an SVG can show
/// it: control characters (which XML forbids, and which drive a terminal)
/// and the invisible marks that reorder or hide what follows (bidi
/// overrides and isolates, direction marks, zero-width and line-separator
/// characters) written as `\u{..}` escapes.
pub fn printable(text: &str) -> String {
    let hidden = |c: char| {
        c.is_control()
            || matches!(c, '\u{061c}' | '\u{200b}'..='\u{200f}' | '\u{2028}'..='\u{202e}' | '\u{2060}'..='\u{2069}' | '\u{feff}' | '\u{fffe}' | '\u{ffff}')
    };
    if !text.chars().any(hidden) {
        return text.to_string();
    }
    text.chars().map(|c| if hidden(c) { c.escape_unicode().to_string() } else { c.to_string() }).collect()
}

/// `n` of a countable `noun` in words: `1 frame`, `0 frames`, `6 agents`.
pub fn counted(n: usize, noun: &str) -> String {
    if n == 1 { format!("1 {noun}") } else { format!("{n} {noun}s") }
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    fn table() -> Table {
        Table::new("t", "A title", "A caption.", &["Name", "F1 σ=0.5", "Note"]).rows(vec![
            vec![Cell::text("pcr"), Cell::stat(0.91234, 0.0123, 3), Cell::text("a, b")],
            vec![Cell::text("none"), Cell::Missing, Cell::Missing],
            vec![Cell::text("ratio"), Cell::num(9.456, 2).strong(), Cell::num(0.5, 3).with_suffix(" ms")],
        ])
    }

    #[test]
    fn markdown_escapes_a_pipe_in_a_cell() {
        assert_eq!(Cell::text("|y| <= 2").markdown(), "\\|y\\| <= 2");
    }

    #[test]
    fn markdown_shows_sd_bold_units_and_dashes() {
        let md = table().markdown(2);
        assert_eq!(
            md,
            "## A title\n\nA caption.\n\n| Name | F1 σ=0.5 | Note |\n| --- | --- | --- |\n\
             | pcr | 0.912 ± 0.012 | a, b |\n| none | — | — |\n| ratio | **9.46** | 0.500 ms |\n"
        );
        assert_eq!(Cell::stat(0.5, 0.0, 2).shown(), "0.50", "no spread, no ±");
        assert_eq!(Cell::num(-0.001, 1).shown(), "0.0", "rounded to zero, unsigned");
        assert_eq!(Cell::stat(-0.0004, 0.1, 3).shown(), "0.000 ± 0.100");
        assert_eq!((Cell::num(-0.05, 1).shown(), Cell::num(-1.0, 0).shown()), ("-0.1".to_string(), "-1".to_string()));
    }

    #[test]
    fn csv_has_an_sd_column_per_numeric_column_and_escapes_text() {
        assert_eq!(
            table().csv(),
            "name,f1_sigma_0.5,f1_sigma_0.5_sd,note,note_sd\npcr,0.91234,0.0123,\"a, b\",\nnone,,,,\nratio,9.456,,0.5,\n"
        );
        let both = tables_csv(&[table()]);
        assert!(both.starts_with("table,name,f1_sigma_0.5,f1_sigma_0.5_sd"));
        for (header, name) in [
            ("Mean σ spurious", "mean_sigma_spurious"),
            ("Masked %", "masked_pct"),
            ("Ours − paper", "ours_minus_paper"),
            ("Mean I~", "mean_i"),
        ] {
            assert_eq!(csv_name(header), name);
        }
        assert!(both.contains("\nt,pcr,0.91234,0.0123,\"a, b\",\n"));
    }

    #[test]
    fn a_document_separates_its_blocks_with_blank_lines() {
        let mut doc = Document::default();
        doc.push(Block::Heading { level: 1, text: "Report".into() });
        doc.push(Block::Paragraph("Two frames.".into()));
        doc.push(Block::Table { level: 3, table: Table::new("x", "X", "", &["A"]).rows(vec![vec![Cell::num(1.0, 1)]]) });
        doc.push(Block::List(vec!["`a`: bad".into()]));
        assert_eq!(doc.markdown(), "# Report\n\nTwo frames.\n\n### X\n\n| A |\n| --- |\n| 1.0 |\n\n- `a`: bad\n");
        assert_eq!(doc.tables().count(), 1);
    }

    #[test]
    fn a_count_of_one_is_singular() {
        assert_eq!(
            (counted(1, "frame"), counted(0, "frame"), counted(6, "agent")),
            ("1 frame".into(), "0 frames".into(), "6 agents".into())
        );
    }
}
