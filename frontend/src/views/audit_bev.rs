//! The selected frame's bird's-eye view and its agents. The view is the
//! server's flagged-agents figure at page size: ego frame with x forward
//! up the page and y left to the left, equal scale; agents as oriented
//! boxes coloured by the physics prior (green ρ ≥ ρ_hi, amber ρ < ρ_lo,
//! grey between), an amber cross on PCR-flagged agents, a green ring on
//! protected ones, the base plan in ink and the PCR-TCM plan dashed blue.
//! It is drawn as an SVG string ([`bev_svg`], pure), so native tests can
//! read what it draws.

use std::fmt::Write as _;

use cadet_core::geometry::box_corners;
use cadet_core::method::physics::LANE_HALF_WIDTH_M;
use cadet_core::record::{AgentRecord, FrameRecord};
use cadet_core::scene::EGO_BOX;
use leptos::prelude::*;

use crate::api::RunParams;
use crate::views::audit_page::AuditState;
use cadet_report::palette::{
    ACCENT, ACCENT_FILL, BENIGN, BENIGN_FILL, CAUSAL, CAUSAL_FILL, HAIRLINE, INK, PANEL, SECONDARY, SPURIOUS, SPURIOUS_FILL, WHITE,
};

/// Pixels per metre, both axes.
const PX_PER_M: f64 = 7.0;
/// Longitudinal extent of the view, metres (as the server's figures).
const VIEW_X_M: (f64, f64) = (-10.0, 60.0);
/// Lateral half-width: fitted to what is in view, within these bounds (m).
const HALF_Y_M: (f64, f64) = (12.0, 25.0);
const LEFT: f64 = 34.0;
const TOP: f64 = 8.0;
const RIGHT: f64 = 8.0;
const BOTTOM: f64 = 36.0;
const FONT: &str = "Inter, Helvetica, Arial, sans-serif";

/// A drawn view.
#[derive(Debug, Clone, PartialEq)]
pub struct BevDrawing {
    pub svg: String,
    pub width: f64,
    pub height: f64,
    /// Agents outside the view.
    pub hidden: usize,
}

/// The view's mapping from ego metres to SVG pixels.
#[derive(Debug, Clone, Copy)]
struct View {
    half_y: f64,
}

impl View {
    fn fitted(r: &FrameRecord) -> Self {
        let in_x = |x: f64| (VIEW_X_M.0..=VIEW_X_M.1).contains(&x);
        let agents = r.agents.iter().filter(|a| in_x(a.x_m)).map(|a| a.y_m.abs() + 0.5 * a.length_m.hypot(a.width_m));
        let plans = [&r.plan_base, &r.plan_tcm].into_iter().flatten().map(|p| p[1].abs());
        let lateral = agents.chain(plans).fold(0.0_f64, f64::max);
        // 2 m clear of the widest thing, in even metres.
        Self { half_y: (2.0 * (lateral / 2.0 + 1.0).ceil()).clamp(HALF_Y_M.0, HALF_Y_M.1) }
    }
    fn plot_w(self) -> f64 {
        2.0 * self.half_y * PX_PER_M
    }
    fn plot_h() -> f64 {
        (VIEW_X_M.1 - VIEW_X_M.0) * PX_PER_M
    }
    fn page(self, (x, y): (f64, f64)) -> (f64, f64) {
        (LEFT + (self.half_y - y) * PX_PER_M, TOP + (VIEW_X_M.1 - x) * PX_PER_M)
    }
    fn contains(self, a: &AgentRecord) -> bool {
        (VIEW_X_M.0..=VIEW_X_M.1).contains(&a.x_m) && a.y_m.abs() <= self.half_y
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

fn points(pts: &[(f64, f64)]) -> String {
    pts.iter().map(|(x, y)| format!("{x:.1},{y:.1}")).collect::<Vec<_>>().join(" ")
}

/// (stroke, fill) of an agent by its physics prior.
fn rho_colors(rho: f64, rho_lo: f64, rho_hi: f64) -> (&'static str, &'static str) {
    if rho >= rho_hi {
        (CAUSAL, CAUSAL_FILL)
    } else if rho < rho_lo {
        (SPURIOUS, SPURIOUS_FILL)
    } else {
        (BENIGN, BENIGN_FILL)
    }
}

/// The agent's audit in words (its tooltip and the agent table's verdict).
pub fn verdict(a: &AgentRecord) -> &'static str {
    match (a.flagged, a.protected, a.flagged_influence_only) {
        (true, _, _) => "PCR flag",
        (false, true, _) => "protected",
        (false, false, true) => "influence-only flag",
        (false, false, false) => "—",
    }
}

/// A plan from the ego origin: solid ink with dots, or (`tcm`) dashed
/// accent with hollow dots, over a white casing; returns its end point.
fn plan_line(out: &mut String, view: View, plan: &[[f64; 2]], class: &str, tcm: bool) -> Option<(f64, f64)> {
    if plan.is_empty() {
        return None;
    }
    let pts: Vec<(f64, f64)> = std::iter::once((0.0, 0.0)).chain(plan.iter().map(|p| (p[0], p[1]))).map(|p| view.page(p)).collect();
    // The base plan goes on top, thinner, so where the plans agree both show.
    let (color, dash, width) = if tcm { (ACCENT, " stroke-dasharray=\"7 5\"", 2.6) } else { (INK, "", 1.6) };
    let _ = write!(
        out,
        r#"<g class="{class}"><polyline points="{}" fill="none" stroke="{WHITE}" stroke-width="5" stroke-opacity="0.85"/>"#,
        points(&pts)
    );
    let _ =
        write!(out, r#"<polyline class="plan-line" points="{}" fill="none" stroke="{color}" stroke-width="{width}"{dash}/>"#, points(&pts));
    for (x, y) in &pts[1..] {
        if tcm {
            let _ = write!(out, r#"<circle cx="{x:.1}" cy="{y:.1}" r="3.6" fill="{ACCENT_FILL}" stroke="{ACCENT}" stroke-width="1.5"/>"#);
        } else {
            let _ = write!(out, r#"<circle cx="{x:.1}" cy="{y:.1}" r="2.2" fill="{INK}"/>"#);
        }
    }
    out.push_str("</g>");
    pts.last().copied()
}

/// A plan's name at its end, with a white halo; `taken` moves it clear of
/// the label before it.
fn plan_label(out: &mut String, (x, y): (f64, f64), text: &str, color: &str, taken: Option<(f64, f64)>) -> (f64, f64) {
    let mut at = (x + 7.0, y + 4.0);
    if let Some((tx, ty)) = taken
        && (tx - at.0).abs() < 40.0
        && (ty - at.1).abs() < 12.0
    {
        at.1 = ty + if at.1 >= ty { 12.0 } else { -12.0 };
    }
    let _ = write!(
        out,
        r#"<text x="{:.1}" y="{:.1}" fill="{color}" font-weight="700" stroke="{WHITE}" stroke-width="3" paint-order="stroke">{text}</text>"#,
        at.0, at.1
    );
    at
}

/// The bird's-eye view of `r` as an SVG document; `selected` is ringed in
/// the accent colour.
pub fn bev_svg(record: &FrameRecord, params: Option<&RunParams>, selected: Option<usize>) -> BevDrawing {
    let (rho_lo, rho_hi) = params.map_or((0.2, 0.6), |p| (p.rho_lo, p.rho_hi));
    let view = View::fitted(record);
    let (pw, ph) = (view.plot_w(), View::plot_h());
    let (width, height) = (LEFT + pw + RIGHT, TOP + ph + BOTTOM);
    let mut s = String::with_capacity(8192);
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width:.0} {height:.0}" width="{width:.0}" height="{height:.0}" font-family="{FONT}" font-size="11">"#
    );
    let _ = write!(s, r#"<defs><clipPath id="bev-clip"><rect x="{LEFT}" y="{TOP}" width="{pw:.1}" height="{ph:.1}"/></clipPath></defs>"#);
    let _ = write!(s, r#"<rect x="{LEFT}" y="{TOP}" width="{pw:.1}" height="{ph:.1}" fill="{PANEL}"/>"#);
    // Corridor band, grid and ticks.
    let (c0, c1) = (view.page((VIEW_X_M.1, LANE_HALF_WIDTH_M)), view.page((VIEW_X_M.0, -LANE_HALF_WIDTH_M)));
    let _ =
        write!(s, r#"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{BENIGN_FILL}"/>"#, c0.0, c0.1, c1.0 - c0.0, c1.1 - c0.1);
    let step = if view.half_y > 14.0 { 10.0 } else { 5.0 };
    let mut y_m = -(view.half_y / step).floor() * step;
    while y_m <= view.half_y + 1e-9 {
        let (x, _) = view.page((0.0, y_m));
        let _ = write!(
            s,
            r#"<line x1="{x:.1}" y1="{TOP}" x2="{x:.1}" y2="{:.1}" stroke="{HAIRLINE}" stroke-width="0.6" stroke-opacity="0.7"/>"#,
            TOP + ph
        );
        let _ = write!(s, r#"<text x="{x:.1}" y="{:.1}" text-anchor="middle" fill="{SECONDARY}">{y_m:.0}</text>"#, TOP + ph + 13.0);
        y_m += step;
    }
    let mut x_m = VIEW_X_M.0;
    while x_m <= VIEW_X_M.1 + 1e-9 {
        let (_, y) = view.page((x_m, 0.0));
        let _ = write!(
            s,
            r#"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="{HAIRLINE}" stroke-width="0.6" stroke-opacity="0.7"/>"#,
            LEFT + pw
        );
        let _ = write!(s, r#"<text x="{:.1}" y="{:.1}" text-anchor="end" fill="{SECONDARY}">{x_m:.0}</text>"#, LEFT - 5.0, y + 4.0);
        x_m += 10.0;
    }
    let _ = write!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle" fill="{INK}" font-size="11.5">lateral y, left positive (m)</text>"#,
        LEFT + pw / 2.0,
        height - 5.0
    );
    for edge in [LANE_HALF_WIDTH_M, -LANE_HALF_WIDTH_M] {
        let (near, far) = (view.page((VIEW_X_M.0, edge)), view.page((VIEW_X_M.1, edge)));
        let _ = write!(
            s,
            r#"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{SECONDARY}" stroke-width="1.1" stroke-dasharray="6 4"/>"#,
            near.0, near.1, far.0, far.1
        );
    }
    s.push_str(r#"<g clip-path="url(#bev-clip)">"#);
    if let Some(gt) = &record.gt_plan {
        let pts: Vec<(f64, f64)> = std::iter::once((0.0, 0.0)).chain(gt.iter().map(|p| (p[0], p[1]))).map(|p| view.page(p)).collect();
        let _ = write!(
            s,
            r#"<polyline class="plan-gt" points="{}" fill="none" stroke="{SECONDARY}" stroke-width="1.4" stroke-dasharray="2 3"/>"#,
            points(&pts)
        );
    }
    let mut hidden = 0;
    for a in &record.agents {
        if !view.contains(a) {
            hidden += 1;
            continue;
        }
        let corners: Vec<(f64, f64)> =
            box_corners(a.x_m, a.y_m, a.length_m, a.width_m, a.yaw_rad).into_iter().map(|p| view.page(p)).collect();
        let (stroke, fill) = rho_colors(a.rho, rho_lo, rho_hi);
        let tip =
            escape(&format!("agent {} · {} · ρ {:.2} · I {:.2} · PCR {:.2} · {}", a.index, a.class, a.rho, a.influence, a.pcr, verdict(a)));
        let _ =
            write!(s, r#"<polygon points="{}" fill="none" stroke="{WHITE}" stroke-width="3.2" stroke-opacity="0.8"/>"#, points(&corners));
        let _ = write!(
            s,
            r#"<polygon class="agent" data-index="{}" points="{}" fill="{fill}" stroke="{stroke}" stroke-width="1.4"><title>{tip}</title></polygon>"#,
            a.index,
            points(&corners)
        );
        let (cx, cy) = view.page((a.x_m, a.y_m));
        let reach = 0.5 * a.length_m.hypot(a.width_m) * PX_PER_M;
        if a.flagged {
            let arm = (reach * 0.75).max(6.0) + 3.0;
            s.push_str(r#"<g class="mark-flag">"#);
            for (color, w) in [(WHITE, 4.4), (SPURIOUS, 2.2)] {
                let _ = write!(
                    s,
                    r#"<path d="M{:.1} {:.1}L{:.1} {:.1}M{:.1} {:.1}L{:.1} {:.1}" stroke="{color}" stroke-width="{w}" stroke-linecap="round"/>"#,
                    cx - arm,
                    cy - arm,
                    cx + arm,
                    cy + arm,
                    cx - arm,
                    cy + arm,
                    cx + arm,
                    cy - arm
                );
            }
            s.push_str("</g>");
        }
        if a.protected {
            let ring = reach.max(5.0) + 5.0;
            let _ = write!(s, r#"<circle cx="{cx:.1}" cy="{cy:.1}" r="{ring:.1}" fill="none" stroke="{WHITE}" stroke-width="4"/>"#);
            let _ = write!(
                s,
                r#"<circle class="mark-protected" cx="{cx:.1}" cy="{cy:.1}" r="{ring:.1}" fill="none" stroke="{CAUSAL}" stroke-width="2"/>"#
            );
        }
        if selected == Some(a.index) {
            let ring = reach.max(5.0) + 10.0;
            let _ = write!(
                s,
                r#"<circle class="mark-selected" cx="{cx:.1}" cy="{cy:.1}" r="{ring:.1}" fill="none" stroke="{ACCENT}" stroke-width="2.4" stroke-dasharray="4 3"/>"#
            );
        }
    }
    let tcm_end = plan_line(&mut s, view, &record.plan_tcm, "plan-tcm", true);
    let base_end = plan_line(&mut s, view, &record.plan_base, "plan-base", false);
    s.push_str("</g>");
    let taken = tcm_end.map(|p| plan_label(&mut s, p, "TCM", ACCENT, None));
    if let Some(p) = base_end {
        plan_label(&mut s, p, "base", INK, taken);
    }
    // The ego on top, with a heading wedge.
    let ego: Vec<(f64, f64)> = box_corners(0.0, 0.0, EGO_BOX.length_m, EGO_BOX.width_m, 0.0).into_iter().map(|p| view.page(p)).collect();
    let wedge: Vec<(f64, f64)> = [(1.9, 0.0), (0.9, 0.55), (0.9, -0.55)].into_iter().map(|p| view.page(p)).collect();
    let _ = write!(
        s,
        r#"<polygon class="ego" points="{}" fill="{WHITE}" stroke="{INK}" stroke-width="1.5"><title>ego vehicle</title></polygon>"#,
        points(&ego)
    );
    let _ = write!(s, r#"<polygon points="{}" fill="{INK}"/>"#, points(&wedge));
    let _ = write!(s, r#"<rect x="{LEFT}" y="{TOP}" width="{pw:.1}" height="{ph:.1}" fill="none" stroke="{HAIRLINE}"/>"#);
    s.push_str("</svg>");
    BevDrawing { svg: s, width, height, hidden }
}

/// The selected frame's record and the run's parameters.
fn selected_frame(state: &AuditState) -> Memo<Option<(FrameRecord, Option<RunParams>)>> {
    let state = *state;
    Memo::new(move |_| {
        let k = state.selected.get()?;
        state.run.with(|r| r.as_ref().and_then(|r| r.frames.get(k).map(|f| (f.clone(), r.params.clone()))))
    })
}

#[component]
pub fn Bev(state: AuditState) -> impl IntoView {
    let frame = selected_frame(&state);
    let drawing = Memo::new(move |_| frame.with(|f| f.as_ref().map(|(f, p)| bev_svg(f, p.as_ref(), state.selected_agent.get()))));
    let count = Memo::new(move |_| state.run.with(|r| r.as_ref().map_or(0, |r| r.frames.len())));
    let step = move |delta: isize| {
        let n = count.get_untracked();
        if n == 0 {
            return;
        }
        let k = state.selected.get_untracked().map_or(0, |k| k.saturating_add_signed(delta).min(n - 1));
        state.selected.set(Some(k));
        state.selected_agent.set(None);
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
            <p class="sub">{move || drawing.with(|d| match d.as_ref().map(|d| d.hidden) {
                Some(0) | None => String::from("ego frame: x forward (up), y left; 7 px per metre"),
                Some(n) => format!("ego frame: x forward (up), y left · {n} agent(s) outside the view"),
            })}</p>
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
                <table id="agent-table">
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
                                let v = verdict(&a);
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
