//! The table view: a report crate `Table` as a captioned HTML table, the
//! same cells the CLI's Markdown and CSV carry (numbers right-aligned, with
//! their value in `data-value`, the headline bold).

use cadet_report::table::Table;
use leptos::prelude::*;

/// A table as a captioned figure with element id `id` (the bench tables
/// here, the audit page's summary tables too).
pub fn table_figure(table: Table, id: String) -> impl IntoView {
    // A column of numbers is right-aligned, its header and its "—" cells too.
    let numeric: Vec<bool> = (0..table.headers.len()).map(|k| table.numeric(k)).collect();
    let header =
        table.headers.clone().into_iter().zip(numeric.clone()).map(|(c, n)| view! { <th class:n=n scope="col">{c}</th> }).collect_view();
    // The figure and its table are named by the title (a screen reader's
    // table list otherwise reads "table" for every one).
    let title_id = format!("{id}-title");
    let (figure_label, table_label) = (title_id.clone(), title_id.clone());
    view! {
        <figure class="table" id=id aria-labelledby=figure_label>
            // A table without a caption has none: no dash that leads nowhere.
            <figcaption><strong id=title_id>{table.title}</strong>{(!table.caption.is_empty()).then(|| format!(" — {}", table.caption))}</figcaption>
            <table aria-labelledby=table_label>
                <thead><tr>{header}</tr></thead>
                <tbody>
                    {table.rows.into_iter().map(|row| {
                        // The first cell names its row (a module, a planner, a
                        // criterion): a row header, so a screen reader reads it
                        // with every cell of the row.
                        let mut cells = row.into_iter().zip(numeric.clone());
                        let row_header = cells.next().map(|(c, n)| {
                            let strong = c.is_strong();
                            view! { <th scope="row" class:n=n class:strong=strong data-value=c.value().map(|v| v.to_string())>{c.shown()}</th> }
                        });
                        view! {
                            <tr>{row_header}{cells.map(|(c, n)| {
                                let strong = c.is_strong();
                                view! { <td class:n=n class:strong=strong data-value=c.value().map(|v| v.to_string())>{c.shown()}</td> }
                            }).collect_view()}</tr>
                        }
                    }).collect_view()}
                </tbody>
            </table>
        </figure>
    }
}
