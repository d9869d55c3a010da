//! The agent inspector: the selected scene's agents as a keyboard-operable
//! list, and for the selected agent every term of rho and PCR with the
//! decision in words. Each part is a memo: a slider step rebuilds only the
//! parts whose words changed (the terms of rho and PCR do not move with
//! theta; the decision may).

use leptos::prelude::*;

use crate::pages::workbench::controls::criterion_label;
use crate::state::workbench::AppState;
use crate::state::workspace::{Verdict, explain, role_name};
use cadet_report::palette::{category_color, role_colors};

fn fmt(v: f64) -> String {
    format!("{v:.3}")
}

#[component]
pub fn Inspector(state: AppState) -> impl IntoView {
    let selection = Memo::new(move |_| state.settings.get().selection);
    let criterion = Memo::new(move |_| state.settings.get().criterion);
    let env = Memo::new(move |_| state.settings.get().env);
    let header = move || {
        let sel = selection.get();
        let env = env.get();
        state
            .with_ws(|w| {
                let (set, scene, _) = w.scene(sel.scene)?;
                let row = w.rows.get(sel.scene)?;
                // The open scene stays open when the list's filter hides it
                // (a link may name both): said, so the two do not disagree unseen.
                let hidden = if env.admits(scene.environment) {
                    String::new()
                } else {
                    format!(" (not in the scene list, which shows {} only)", env.name())
                };
                Some(format!(
                    "seed {} · scene {}{hidden} · {} · {} agents · {} flagged · {} missed · {} false · TCM correction {:+.2} m{}",
                    set.seed,
                    scene.id,
                    scene.environment.name(),
                    row.agents,
                    row.flags,
                    row.missed,
                    row.false_flags,
                    row.correction_m,
                    if row.reaches_agent { " — the TCM plan reaches an in-corridor agent" } else { "" }
                ))
            })
            .flatten()
            .unwrap_or_else(|| String::from("no scene yet"))
    };
    let agents = Memo::new(move |_| {
        let sel = selection.get();
        state
            .with_ws(|w| {
                let Some((_, scene, frame)) = w.scene(sel.scene) else { return Vec::new() };
                let flags = w.flags.get(sel.scene).cloned().unwrap_or_default();
                frame
                    .agents
                    .iter()
                    .zip(&scene.truth)
                    .enumerate()
                    .map(|(k, (a, t))| (k, t.category, t.role, flags.get(k).copied().unwrap_or(false), a.protected))
                    .collect::<Vec<_>>()
            })
            .unwrap_or_default()
    });
    let explanation = Memo::new(move |_| {
        let sel = selection.get();
        let agent = sel.agent?;
        state
            .with_ws(|w| {
                let (set, scene, frame) = w.scene(sel.scene)?;
                let (a, t) = (frame.agents.get(agent)?, scene.truth.get(agent)?);
                let flagged = w.flags.get(sel.scene)?.get(agent).copied()?;
                let rejected = set.rejected.get(t.category.index()).copied().unwrap_or(false);
                Some(explain(a, t, flagged, w.criterion, &w.params, rejected))
            })
            .flatten()
    });
    // The detail's frame is rebuilt only when the agent or its verdict changes.
    let verdict = Memo::new(move |_| explanation.with(|e| e.as_ref().map(|e| e.verdict)));
    let terms = Memo::new(move |_| {
        let sel = selection.get();
        let agent = sel.agent?;
        state
            .with_ws(|w| {
                let (_, scene, frame) = w.scene(sel.scene)?;
                let (a, t) = (frame.agents.get(agent)?, scene.truth.get(agent)?);
                let ph = &a.physics;
                let terms: Vec<(&'static str, String, &'static str)> = vec![
                    ("class", format!("{} ({})", t.category.name(), role_name(t.role)), "construction ground truth"),
                    ("confidence c", fmt(ph.confidence), "detection score"),
                    ("path relevance π", fmt(ph.path_relevance), "corridor overlap of the 2 s forecast"),
                    (
                        "TTC",
                        ph.ttc_s.map_or_else(|| String::from("∞ (never meets)"), |t| format!("{t:.2} s")),
                        "boxes at constant velocity",
                    ),
                    ("urgency τ", fmt(ph.urgency), "clip(1 − TTC / 4 s, 0, 1)"),
                    ("class weight ω", fmt(ph.class_weight), "1.0 VRU, 0.9 vehicle, 0.6 static"),
                    ("ρ", fmt(ph.rho), "c · max(π, τ) · ω"),
                    ("raw influence r", format!("{:.3} m", a.influence_raw_m), "plan change when removed"),
                    ("normalised influence I", fmt(a.influence), "r / max r in the scene"),
                    ("σ", fmt(a.sigma), "class spread across environments"),
                    ("PCR", fmt(a.pcr), "I (1 − ρ)(1 + λσ), gated at ρ_hi"),
                ];
                Some(terms)
            })
            .flatten()
    });
    view! {
        <section class="panel inspector" aria-labelledby="inspector-title">
            <header>
                <h2 id="inspector-title">"Agent inspector"</h2>
                <p class="sub" id="inspector-scene">{header}</p>
            </header>
            <ul class="agents" aria-label="Agents of the scene">
                {move || {
                    let sel = selection.get();
                    agents
                        .get()
                        .into_iter()
                        .map(|(k, cat, role, flagged, protected)| {
                            let (stroke, fill) = role_colors(role);
                            let pressed = sel.agent == Some(k);
                            view! {
                                <li>
                                    <button
                                        type="button"
                                        class="agent"
                                        class:selected=pressed
                                        aria-pressed=pressed.to_string()
                                        on:click=move |_| state.change(|s| s.selection.agent = Some(k))
                                    >
                                        <span class="chip" style=format!("background:{fill};border-color:{stroke}")></span>
                                        <span class="dot" style=format!("background:{}", category_color(cat))></span>
                                        {format!("{k} {}", cat.name())}
                                        // The marks are for the eye; the words are in the button's name.
                                        {flagged.then_some(view! { <span class="mark flag" title="flagged" aria-hidden="true">"✕"</span><span class="visually-hidden">" flagged"</span> })}
                                        {protected.then_some(view! { <span class="mark protect" title="protected" aria-hidden="true">"◯"</span><span class="visually-hidden">" protected"</span> })}
                                    </button>
                                </li>
                            }
                        })
                        .collect_view()
                }}
            </ul>
            {move || match (selection.get().agent, verdict.get()) {
                (Some(agent), Some(verdict)) => {
                    let verdict_class = match verdict {
                        Verdict::Flagged => "verdict flagged",
                        Verdict::Protected => "verdict protected",
                        Verdict::LeftAlone => "verdict alone",
                    };
                    view! {
                        <div class="agent-detail" id="agent-detail">
                            <p class=verdict_class id="verdict">
                                {move || format!("Agent {agent}: {} by {}", verdict.label(), criterion_label(criterion.get()))}
                            </p>
                            <dl class="terms">
                                {move || terms.get().unwrap_or_default().into_iter().map(|(name, value, note)| view! {
                                    <dt>{name}</dt>
                                    <dd data-term=name><span class="v">{value}</span><span class="note">{note}</span></dd>
                                }).collect_view()}
                            </dl>
                            <ul class="why" id="why">
                                {move || explanation.get().map(|e| e.lines).unwrap_or_default().into_iter().map(|l| view! { <li>{l}</li> }).collect_view()}
                            </ul>
                        </div>
                    }.into_any()
                }
                _ => view! { <p class="empty">"Select an agent: here, in the scene list, or by clicking a point of the plane."</p> }.into_any(),
            }}
        </section>
    }
}
