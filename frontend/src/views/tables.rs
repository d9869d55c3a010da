//! The tables: flag quality of every criterion on the current set (updates
//! with every slider move), and the bench tables — `cadet bench --format
//! json` for the same settings — computed in the worker, with CSV / JSON export.

use leptos::prelude::*;

use crate::app::{AppState, BenchState};
use crate::bench::{Table, tables, to_csv};
use crate::views::controls::criterion_label;
use crate::web;

#[component]
fn TableView(table: Table) -> impl IntoView {
    let id = format!("table-{}", table.id);
    view! {
        <figure class="table" id=id.clone()>
            <figcaption><strong>{table.title}</strong>" — "{table.caption}</figcaption>
            <table>
                <thead><tr>{table.columns.into_iter().map(|c| view! { <th>{c}</th> }).collect_view()}</tr></thead>
                <tbody>
                    {table.rows.into_iter().map(|row| view! {
                        <tr>{row.into_iter().map(|c| {
                            let numeric = c.value.is_some();
                            view! { <td class:n=numeric data-value=c.value.map(|v| v.to_string())>{c.text}</td> }
                        }).collect_view()}</tr>
                    }).collect_view()}
                </tbody>
            </table>
        </figure>
    }
}

/// Flag quality of every criterion on the audited set, re-thresholded live.
#[component]
fn QualityTable(state: AppState) -> impl IntoView {
    let rows = move || state.with_ws(|w| w.quality.clone()).unwrap_or_default();
    view! {
        <figure class="table" id="table-quality">
            <figcaption>
                <strong>"Flag quality on this set"</strong>
                {move || {
                    let s = state.settings.get();
                    format!(" — {} planner, noise σ = {:.1} m, {} seed(s) × {} scenes; re-thresholded without re-ablation on every slider move.",
                        s.planner.name(), s.noise, s.seeds, s.scenes)
                }}
            </figcaption>
            <table>
                <thead><tr><th>"criterion"</th><th class="n">"flagged"</th><th class="n">"precision"</th><th class="n">"recall"</th><th class="n">"F1"</th></tr></thead>
                <tbody>
                    {move || {
                        let current = state.settings.get().criterion;
                        rows().into_iter().map(|q| view! {
                            <tr class:selected={q.criterion == current} data-criterion=q.criterion.name()>
                                <td>{criterion_label(q.criterion)}</td>
                                <td class="n" data-col="flagged">{q.flagged.to_string()}</td>
                                <td class="n" data-col="precision">{format!("{:.3}", q.score.precision)}</td>
                                <td class="n" data-col="recall">{format!("{:.3}", q.score.recall)}</td>
                                <td class="n" data-col="f1">{format!("{:.3}", q.score.f1)}</td>
                            </tr>
                        }).collect_view()
                    }}
                </tbody>
            </table>
        </figure>
    }
}

#[component]
pub fn Tables(state: AppState, on_png: Callback<()>) -> impl IntoView {
    // The last report stays on the page (dimmed) while the next one computes,
    // so the tables are rebuilt once per report, not on every slider step.
    let last = Memo::new(move |prev: Option<&Option<std::sync::Arc<serde_json::Value>>>| match state.bench.get() {
        BenchState::Done { report, .. } => Some(report),
        _ => prev.cloned().flatten(),
    });
    let report = move || last.get();
    let status = move || match state.bench.get() {
        BenchState::Waiting => String::from("waiting for the first audit"),
        BenchState::Running { command } => format!("computing in the background: {command}"),
        BenchState::Done { ms, command, in_worker, .. } => {
            format!("{command} — {ms:.0} ms {}", if in_worker { "in the worker" } else { "on the main thread" })
        }
        BenchState::Failed(e) => format!("failed: {e}"),
    };
    let busy = move || matches!(state.bench.get(), BenchState::Running { .. });
    let export_csv = move |_| {
        if let Some(r) = report() {
            web::download_text("cadet-tables.csv", "text/csv", &to_csv(&tables(&r)));
        }
    };
    let export_json = move |_| {
        if let Some(r) = report() {
            web::download_text("cadet-bench.json", "application/json", &serde_json::to_string_pretty(&*r).unwrap_or_default());
        }
    };
    view! {
        <section class="panel tables" aria-labelledby="tables-title">
            <header>
                <h2 id="tables-title">"Tables"</h2>
                <div class="exports" role="group" aria-label="Export">
                    <button type="button" id="export-csv" on:click=export_csv disabled=move || report().is_none()>"CSV"</button>
                    <button type="button" id="export-json" on:click=export_json disabled=move || report().is_none()>"JSON"</button>
                    <button type="button" id="export-png" on:click=move |_| on_png.run(())>"scene PNG"</button>
                </div>
            </header>
            <QualityTable state />
            <p class="bench-status" id="bench-status" class:busy=busy aria-live="polite">{status}</p>
            <div class="bench-tables" class:stale=busy>
                {move || report().map(|r| tables(&r).into_iter().map(|t| view! { <TableView table=t /> }).collect_view())}
            </div>
        </section>
    }
}
