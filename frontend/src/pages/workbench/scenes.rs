//! The scene list, sortable by plan correction under TCM, flag count and
//! errors against ground truth; a row opens the scene.

use leptos::prelude::*;

use crate::state::settings::{EnvFilter, GenKey, Selection};
use crate::state::workbench::AppState;
use crate::state::workspace::{ListPage, SceneRow, SortKey, sorted_rows};

/// Rows shown at once; the rest are on the next pages.
const SHOWN: usize = 60;

/// One cell of a row: its text and whether it is marked bad.
#[derive(Debug, Clone, PartialEq, Eq)]
struct CellText {
    text: String,
    bad: bool,
}

/// The eight cells of a row, as the table shows them.
fn cells(r: &SceneRow) -> [CellText; 8] {
    let c = |text: String, bad: bool| CellText { text, bad };
    [
        c(r.seed.to_string(), false),
        c(format!("#{}", r.id), false),
        c(r.environment.name().to_string(), false),
        c(r.agents.to_string(), false),
        c(r.flags.to_string(), false),
        c(r.missed.to_string(), r.missed > 0),
        c(r.false_flags.to_string(), r.false_flags > 0),
        c(format!("{}{:+.2}", if r.reaches_agent { "⚠ " } else { "" }, r.correction_m), r.reaches_agent),
    ]
}

/// Column classes: numbers right-aligned.
const NUMERIC: [bool; 8] = [false, false, false, true, true, true, true, true];
const REACHES: &str = "the TCM plan comes within 0.5 m of an in-corridor agent";

/// Writes `rows` into the table body's fixed rows, touching only the cells
/// (and row attributes) that differ from what `shown` says is there.
fn write_rows(body: &web_sys::Element, shown: &mut Vec<(Option<SceneRow>, bool)>, rows: &[SceneRow], selected: usize) {
    shown.resize(SHOWN, (None, false));
    let mut tr = body.first_element_child();
    for (place, was) in shown.iter_mut().enumerate() {
        let Some(row_el) = tr else { return };
        tr = row_el.next_element_sibling();
        let now = rows.get(place);
        let is_selected = now.is_some_and(|r| r.flat == selected);
        if (was.0.as_ref(), was.1) == (now, is_selected) {
            continue;
        }
        if was.0.is_none() != now.is_none() {
            let _ = row_el.toggle_attribute_with_force("hidden", now.is_none());
        }
        if was.1 != is_selected {
            row_el.set_class_name(if is_selected { "selected" } else { "" });
            // The open scene's button says so, as the agent buttons do.
            if let Some(button) = row_el.query_selector("button").ok().flatten() {
                let _ = if is_selected { button.set_attribute("aria-current", "true") } else { button.remove_attribute("aria-current") };
            }
        }
        if was.0.as_ref().map(|r| r.flat) != now.map(|r| r.flat) {
            match now {
                Some(r) => {
                    let _ = row_el.set_attribute("data-flat", &r.flat.to_string());
                }
                None => {
                    let _ = row_el.remove_attribute("data-flat");
                }
            }
        }
        let old = was.0.as_ref().map(cells);
        let new = now.map(cells);
        let mut td = row_el.first_element_child();
        for k in 0..8 {
            let Some(cell) = td else { break };
            td = cell.next_element_sibling();
            let blank = CellText { text: String::new(), bad: false };
            let before = old.as_ref().map_or(&blank, |c| &c[k]);
            let after = new.as_ref().map_or(&blank, |c| &c[k]);
            if before.text != after.text {
                // The scene cell's text is its button's; a text node, once
                // there, is rewritten in place.
                let holder = if k == 1 { cell.first_element_child().unwrap_or_else(|| cell.clone()) } else { cell.clone() };
                match holder.first_child().filter(|n| n.node_type() == web_sys::Node::TEXT_NODE) {
                    Some(text) => text.set_node_value(Some(&after.text)),
                    // The first time (an empty cell, or the renderer's placeholder comment).
                    None => holder.set_text_content(Some(&after.text)),
                }
            }
            if before.bad != after.bad {
                cell.set_class_name(match (NUMERIC[k], after.bad) {
                    (true, true) => "n bad",
                    (true, false) => "n",
                    (false, _) => "",
                });
                if k == 7 {
                    if after.bad {
                        let _ = cell.set_attribute("title", REACHES);
                    } else {
                        let _ = cell.remove_attribute("title");
                    }
                }
            }
        }
        *was = (now.cloned(), is_selected);
    }
}

/// What the count under the list says.
fn count_text(l: &Listing) -> String {
    match &l.page {
        Some(p) if l.total > p.rows.len() && p.rows.len() == 1 => format!("scene {} of {}", p.rows.end, l.total),
        Some(p) if l.total > p.rows.len() => format!("scenes {}–{} of {}", p.rows.start + 1, p.rows.end, l.total),
        _ => format!("{} of {} scenes shown", l.rows.len(), l.total),
    }
}

/// What the page shown follows: when any of these changes (the open scene,
/// from the list, the plane or the URL; the order; the filter; a new set)
/// the list shows the page that holds the open scene, or the first when
/// the filter hides it. The pager moves away from there until one changes.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Anchor {
    key: SortKey,
    env: EnvFilter,
    scene: usize,
    set: GenKey,
}

/// What the list shows: one page of the sorted, filtered rows.
#[derive(Debug, Clone, PartialEq, Default)]
struct Listing {
    rows: Vec<SceneRow>,
    total: usize,
    page: Option<ListPage>,
    /// Where the open scene stands in the sorted list; `None` when the
    /// environment filter hides it.
    open_at: Option<usize>,
    anchor: Option<Anchor>,
}

#[component]
pub fn SceneList(state: AppState) -> impl IntoView {
    // One sort per change, shared by the rows and the count below them.
    let env = Memo::new(move |_| state.settings.get().env);
    let selected = Memo::new(move |_| state.settings.get().selection.scene);
    // The page the pager chose, with the anchor it was chosen under.
    let chosen = RwSignal::new(None::<(Anchor, usize)>);
    let listing = Memo::new(move |_| {
        let key = state.sort.get();
        let env = env.get();
        let sel = selected.get();
        let chosen = chosen.get();
        state
            .with_ws(|w| {
                let all = sorted_rows(w.visible(env), key);
                let open_at = all.iter().position(|r| r.flat == sel);
                let anchor = Anchor { key, env, scene: sel, set: w.key };
                let page = match chosen {
                    Some((a, page)) if a == anchor => page,
                    _ => open_at.map_or(0, |at| ListPage::holding(at, SHOWN)),
                };
                let page = ListPage::of(all.len(), page, SHOWN);
                Listing {
                    rows: all[page.rows.clone()].iter().map(|r| (*r).clone()).collect(),
                    total: all.len(),
                    open_at,
                    page: Some(page),
                    anchor: Some(anchor),
                }
            })
            .unwrap_or_default()
    });
    let go = move |page: usize| {
        if let Some(anchor) = listing.with_untracked(|l| l.anchor) {
            chosen.set(Some((anchor, page)));
        }
    };
    let page_no = move || listing.with(|l| l.page.as_ref().map_or(0, |p| p.page));
    let pages = move || listing.with(|l| l.page.as_ref().map_or(1, |p| p.pages));
    let open_page = move || listing.with(|l| l.open_at.map(|at| ListPage::holding(at, SHOWN)));
    let step = move |delta: isize| {
        let to = page_no().saturating_add_signed(delta).min(pages().saturating_sub(1));
        go(to);
        crate::web::refocus_pager_at_end(to, pages(), "#scenes-prev", "#scenes-next");
    };
    let body = NodeRef::<leptos::html::Tbody>::new();
    // What each place of the table shows now: (row, selected).
    let shown = StoredValue::new(Vec::<(Option<SceneRow>, bool)>::new());
    let open = move |place: usize| {
        if let Some(flat) = shown.with_value(|s| s.get(place).and_then(|(r, _)| r.as_ref().map(|r| r.flat))) {
            state.change(|s| s.selection = Selection { scene: flat, agent: None });
        }
    };
    Effect::new(move |_| {
        let sel = selected.get();
        let Some(body) = body.get() else { return };
        listing.with(|l| shown.update_value(|shown| write_rows(&body, shown, &l.rows, sel)));
    });
    let sort_button = move |key: SortKey| {
        view! {
            <button
                type="button"
                class="sort"
                class:active=move || state.sort.get() == key
                aria-pressed=move || (state.sort.get() == key).to_string()
                data-sort=key.name()
                on:click=move |_| state.sort.set(key)
            >
                {key.label()}
            </button>
        }
    };
    view! {
        <section class="panel scenes" aria-labelledby="scenes-title">
            <header>
                <h2 id="scenes-title">"Scenes"</h2>
                <div class="sorts" role="group" aria-label="Sort scenes by">
                    <span class="sub">"sort by"</span>
                    {SortKey::ALL.into_iter().map(sort_button).collect_view()}
                </div>
            </header>
            <div class="scroll">
                <table id="scene-table" aria-labelledby="scenes-title">
                    <thead>
                        <tr><th>"seed"</th><th>"scene"</th><th>"env"</th><th class="n">"agents"</th><th class="n">"flags"</th>
                            <th class="n">"missed"</th><th class="n">"false"</th><th class="n">"TCM Δx (m)"</th></tr>
                    </thead>
                    // Rows built once, one per place in the list: a slider step
                    // re-sorts and rewrites only the cells whose text changed
                    // (no row is built, moved or dropped, and no reactive node
                    // per cell: this table changes on every step).
                    <tbody node_ref=body>
                        {(0..SHOWN)
                            .map(|place| {
                                view! {
                                    <tr hidden>
                                        <td></td>
                                        <td><button type="button" class="link" on:click=move |_| open(place)></button></td>
                                        <td></td>
                                        <td class="n"></td>
                                        <td class="n"></td>
                                        <td class="n"></td>
                                        <td class="n"></td>
                                        <td class="n"></td>
                                    </tr>
                                }
                            })
                            .collect_view()}
                    </tbody>
                </table>
            </div>
            <div class="pager" role="group" aria-label="Scene pages">
                <p class="sub" id="scene-count">{move || listing.with(count_text)}</p>
                <Show when=move || { pages() > 1 }>
                    <button type="button" id="scenes-prev" aria-label="Previous scenes" disabled=move || page_no() == 0
                        on:click=move |_| step(-1)>"‹"</button>
                    <span class="at">{move || format!("page {} of {}", page_no() + 1, pages())}</span>
                    <button type="button" id="scenes-next" aria-label="Next scenes" disabled=move || { page_no() + 1 >= pages() }
                        on:click=move |_| step(1)>"›"</button>
                </Show>
                <Show when=move || open_page().is_some_and(|p| p != page_no())>
                    <button type="button" id="scenes-open" on:click=move |_| {
                        if let Some(p) = open_page() {
                            go(p);
                            // This button goes once its page shows: the keyboard goes to the open scene.
                            crate::web::after_updates(|| crate::web::focus("#scene-table tbody tr.selected button"));
                        }
                    }>"show the open scene"</button>
                </Show>
                <Show when=move || listing.with(|l| l.total > 0 && l.open_at.is_none())>
                    <span class="sub" id="scenes-open-hidden">"the open scene is not in this environment filter"</span>
                </Show>
            </div>
        </section>
    }
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use cadet_core::bench::spurgen::Environment;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn cells_say_what_a_row_holds_and_mark_the_bad_ones() {
        let r = SceneRow {
            flat: 7,
            seed: 2,
            id: 31,
            environment: Environment::Rain,
            agents: 5,
            flags: 2,
            missed: 0,
            false_flags: 1,
            correction_m: 12.345,
            reaches_agent: true,
        };
        let c = cells(&r);
        let texts: Vec<&str> = c.iter().map(|c| c.text.as_str()).collect();
        assert_eq!(texts, ["2", "#31", "rain", "5", "2", "0", "1", "⚠ +12.35"]);
        assert_eq!(c.iter().map(|c| c.bad).collect::<Vec<_>>(), [false, false, false, false, false, false, true, true]);
    }
}
