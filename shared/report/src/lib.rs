//! `cadet-report` turns the method's typed results into what people read:
//! the paper's tables (Markdown, CSV, and the rows the browser's table view
//! shows) and its figures (SVG), in one palette. The CLI, the server and the
//! browser all draw through here, so every surface shows the same cells and
//! pictures.
//!
//! Pure, like the core: no IO, no clock, no randomness; it builds for
//! native and `wasm32-unknown-unknown`. Writing files is the caller's.
//!
//! | module | one idea |
//! |---|---|
//! | [`table`] | tables and documents: cells, Markdown, CSV |
//! | [`bench_tables`] | the synthetic tables of the bench report (tables.md, one CSV each) |
//! | [`audit_tables`] | the real-planner tables of a summary (summary.md) |
//! | [`bench_figures`] | the bench's SVG figures |
//! | [`audit_figures`] | the audit's SVG figures |
//! | [`palette`] | the colours, one meaning each |
//! | `svg` | the SVG toolkit both figure sets draw with (crate-private) |

pub mod audit_figures;
pub mod audit_tables;
pub mod bench_figures;
pub mod bench_tables;
pub mod palette;
mod svg;
pub mod table;

/// A figure: its file name and its SVG document.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    pub name: String,
    pub svg: String,
}

impl Figure {
    pub fn new(name: impl Into<String>, svg: String) -> Self {
        Self { name: name.into(), svg }
    }
}

// `wasm-pack test --headless --chrome`: the unit tests run in the browser.
#[cfg(all(test, target_arch = "wasm32"))]
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);
