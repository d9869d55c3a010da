//! The selected frame's bird's-eye view and its agents. The view is
//! `cadet-report`'s [`frame_view`], the PCR panel of the server's
//! flagged-agents figure: ego frame with x forward up the page and y left
//! to the left, equal scale; agents coloured by the physics prior, PCR
//! flags crossed, protected agents ringed, the base plan in ink and the
//! PCR-TCM plan dashed blue. The page only adds the frame stepper, the
//! legend and the agent table.

use cadet_api::RunParams;
use cadet_core::method::physics::PhysicsParams;
use cadet_core::record::FrameRecord;
use cadet_report::audit_figures::{agent_verdict, frame_view};
use cadet_report::palette::{ACCENT, BENIGN, BENIGN_FILL, CAUSAL, CAUSAL_FILL, INK, SECONDARY, SPURIOUS, SPURIOUS_FILL};
use leptos::prelude::*;

use super::state::AuditState;
use crate::state::audit::run_params;

/// The selected frame's record and the run's parameters.
fn selected_frame(state: &AuditState) -> Memo<Option<(FrameRecord, Option<RunParams>)>> {
    let state = *state;
    Memo::new(move |_| {
        let k = state.selected.get()?;
        state.run.with(|r| r.as_ref().and_then(|r| r.frames.get(k).map(|f| (f.clone(), r.params))))
    })
}

#[component]
pub fn Bev(state: AuditState) -> impl IntoView {
    let frame = selected_frame(&state);
    // The server audits with the default physics prior (DESIGN.md section 2).
    let physics = PhysicsParams::default();
    let drawing = Memo::new(move |_| {
        frame.with(|f| f.as_ref().map(|(f, p)| frame_view(f, &run_params(p.as_ref()), &physics, state.selected_agent.get())))
    });
    let count = Memo::new(move |_| state.run.with(|r| r.as_ref().map_or(0, |r| r.frames.len())));
    let step = move |delta: isize| {
        let n = count.get_untracked();
        if n == 0 {
            return;
        }
        let k = state.selected.get_untracked().map_or(0, |k| k.saturating_add_signed(delta).min(n - 1));
        state.selected.set(Some(k));
        state.selected_agent.set(None);
        crate::web::refocus_pager_at_end(k, n, "#bev-prev", "#bev-next");
    };
    let title = move || {
        frame.with(|f| {
            f.as_ref().map_or_else(
                || String::from("no frame yet"),
                |(f, _)| format!("{} · {} · {} agents", f.frame_id, f.environment, f.n_agents),
            )
        })
    };
    let label = move || {
        frame.with(|f| {
            f.as_ref().map_or_else(String::new, |(f, _)| {
                let flagged = f.agents.iter().filter(|a| a.flagged).count();
                let protected = f.agents.iter().filter(|a| a.protected).count();
                format!(
                    "Bird's-eye view of frame {}: {} agents, {flagged} flagged by PCR, {protected} protected; the base plan and the PCR-TCM plan from the ego",
                    f.frame_id, f.n_agents
                )
            })
        })
    };
    let at = move || state.selected.get().map(|k| format!("{} / {}", k + 1, count.get())).unwrap_or_default();
    let caption = move || {
        drawing.with(|d| match d.as_ref() {
            None => String::new(),
            Some(d) if d.hidden == 0 => format!("ego frame: x forward (up), y left; {:.0} px per metre", d.px_per_m),
            Some(d) => {
                format!("ego frame: x forward (up), y left; {:.0} px per metre · {} agent(s) outside the view", d.px_per_m, d.hidden)
            }
        })
    };
    view! {
        <section class="panel bev" aria-labelledby="bev-title">
            <header>
                <h2 id="bev-title">"Bird's-eye view"</h2>
                <div class="exports" role="group" aria-label="Frame">
                    <button type="button" id="bev-prev" aria-label="Previous frame" on:click=move |_| step(-1)
                        disabled=move || state.selected.get().is_none_or(|k| k == 0)>"‹"</button>
                    <span class="at">{at}</span>
                    <button type="button" id="bev-next" aria-label="Next frame" on:click=move |_| step(1)
                        disabled=move || state.selected.get().is_none_or(|k| k + 1 >= count.get())>"›"</button>
                </div>
                <p class="sub" id="bev-frame">{title}</p>
            </header>
            <div class="bev-canvas" id="bev" role="img" aria-label=label
                inner_html=move || drawing.with(|d| d.as_ref().map(|d| d.svg.clone()).unwrap_or_default())></div>
            <p class="sub">{caption}</p>
            <ul class="legend">
                <li><span class="swatch" style=format!("background:{CAUSAL_FILL};border-color:{CAUSAL}")></span>"ρ ≥ ρ_hi"</li>
                <li><span class="swatch" style=format!("background:{BENIGN_FILL};border-color:{BENIGN}")></span>"between"</li>
                <li><span class="swatch" style=format!("background:{SPURIOUS_FILL};border-color:{SPURIOUS}")></span>"ρ < ρ_lo"</li>
                <li><span class="mark flag">"✕"</span>"PCR flag (masked by TCM)"</li>
                <li><span class="dot ring protect-ring"></span>"protected"</li>
                <li><span class="line" style=format!("background:{INK}")></span>"base plan"</li>
                <li><span class="line dashed" style=format!("color:{ACCENT}")></span>"PCR-TCM plan"</li>
                <li><span class="line dotted" style=format!("color:{SECONDARY}")></span>"logged trajectory"</li>
            </ul>
        </section>
    }
}

/// The selected frame's agents, every number of its audit; a row rings
/// the agent in the view.
#[component]
pub fn AgentTable(state: AuditState) -> impl IntoView {
    let frame = selected_frame(&state);
    // Keyed by frame and agent: another frame's agent k is another row.
    let agents = Memo::new(move |_| {
        let k = state.selected.get();
        frame.with(|f| f.as_ref().map(|(f, _)| f.agents.iter().map(|a| (k, a.clone())).collect::<Vec<_>>()).unwrap_or_default())
    });
    let title =
        move || frame.with(|f| f.as_ref().map_or_else(|| String::from("Agents"), |(f, _)| format!("Agents of frame {}", f.frame_id)));
    let fmt = |v: f64| format!("{v:.3}");
    view! {
        <section class="panel agents-panel" aria-labelledby="agents-title">
            <header>
                <h2 id="agents-title">{title}</h2>
                <p class="sub">"ρ physics prior · I influence normalised per frame · Δ relative plan change when ablated · σ instability across environments · PCR = I (1 − ρ)(1 + λσ), gated at ρ_hi"</p>
            </header>
            <div class="scroll">
                <table id="agent-table" aria-labelledby="agents-title">
                    <thead>
                        <tr>
                            <th class="n">"agent"</th><th>"class"</th><th class="n">"score"</th><th class="n">"ρ"</th><th class="n">"I"</th>
                            <th class="n">"Δ"</th><th class="n">"σ"</th><th class="n">"PCR"</th><th class="n">"TTC (s)"</th>
                            <th class="n">"x (m)"</th><th class="n">"y (m)"</th><th>"audit"</th>
                        </tr>
                    </thead>
                    <tbody>
                        <For each=move || agents.get() key=|(k, a)| (*k, a.index) let:pair>
                            {
                                let a = pair.1;
                                let k = a.index;
                                let v = agent_verdict(&a);
                                view! {
                                    <tr class:selected=move || state.selected_agent.get() == Some(k)>
                                        <td class="n">
                                            <button type="button" class="link" aria-label=format!("Ring agent {k} in the view")
                                                aria-pressed=move || (state.selected_agent.get() == Some(k)).to_string()
                                                on:click=move |_| state.selected_agent.update(|s| *s = if *s == Some(k) { None } else { Some(k) })>
                                                {k}
                                            </button>
                                        </td>
                                        <td>{a.class.clone()}</td>
                                        <td class="n">{fmt(a.score)}</td>
                                        <td class="n">{fmt(a.rho)}</td>
                                        <td class="n">{fmt(a.influence)}</td>
                                        <td class="n">{fmt(a.influence_rel)}</td>
                                        <td class="n">{fmt(a.sigma)}</td>
                                        <td class="n">{fmt(a.pcr)}</td>
                                        <td class="n">{a.ttc_s.map_or_else(|| String::from("—"), |t| format!("{t:.1}"))}</td>
                                        <td class="n">{format!("{:.1}", a.x_m)}</td>
                                        <td class="n">{format!("{:.1}", a.y_m)}</td>
                                        <td class:flag=a.flagged class:protect={a.protected && !a.flagged}>{v}</td>
                                    </tr>
                                }
                            }
                        </For>
                    </tbody>
                </table>
            </div>
        </section>
    }
}
