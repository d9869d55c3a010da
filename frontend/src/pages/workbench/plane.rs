//! The influence–physics plane (canvas 2D): every agent of the visible
//! scenes at (rho, I), coloured by category, over PCR's decision regions,
//! which move with theta, rho_lo, rho_hi and lambda. Clicking a point opens
//! its scene and agent; so does the keyboard: the plane takes focus, the
//! arrow keys step a cursor through the points from left to right (by rho,
//! then influence), Home and End jump to the ends, Enter or Space opens the
//! point, and the line under the plane (read aloud as it changes) names the
//! point under the cursor. Four stacked canvases, each redrawn only when what
//! it shows changes: regions (parameters), axes (never), points (a new
//! audit or filter), marks (every re-threshold).

use cadet_core::bench::spurgen::Category;
use cadet_core::method::pcr::flag_boundary;
use leptos::prelude::*;
use wasm_bindgen::JsCast;

use crate::state::settings::Selection;
use crate::state::workbench::AppState;
use cadet_report::palette::{ACCENT, CAUSAL, CAUSAL_FILL, HAIRLINE, INK, PANEL, SECONDARY, SPURIOUS, SPURIOUS_FILL, WHITE, category_color};

const CSS_W: f64 = 520.0;
const CSS_H: f64 = 400.0;
const PAD: f64 = 0.025;
const LEFT: f64 = 54.0;
/// Room above the plot for the regions' names.
const TOP: f64 = 26.0;
const RIGHT: f64 = 14.0;
const BOTTOM: f64 = 42.0;
/// The axes' and labels' font.
const AXIS_FONT: &str = "11px Inter, Helvetica, Arial, sans-serif";
/// Largest distance (CSS px) at which a click picks a point.
const PICK_PX: f64 = 8.0;

/// One drawn point, for picking.
#[derive(Debug, Clone, Copy)]
struct Hit {
    x: f64,
    y: f64,
    flat: usize,
    agent: usize,
}

fn px(rho: f64) -> f64 {
    LEFT + (rho + PAD) / (1.0 + 2.0 * PAD) * (CSS_W - LEFT - RIGHT)
}
fn py(i: f64) -> f64 {
    TOP + (1.0 + PAD - i) / (1.0 + 2.0 * PAD) * (CSS_H - TOP - BOTTOM)
}

/// The bottom layer: background and decision regions. Redrawn when a
/// parameter moves.
fn draw_regions(ctx: &web_sys::CanvasRenderingContext2d, state: &AppState) {
    let s = state.settings.get_untracked();
    let p = s.params;
    let (rho_lo, rho_hi, lambda) = (p.rho_lo(), p.rho_hi(), p.lambda());
    ctx.set_fill_style_str(WHITE);
    ctx.fill_rect(0.0, 0.0, CSS_W, CSS_H);
    let (x0, x1, y0, y1) = (px(-PAD), px(1.0 + PAD), py(1.0 + PAD), py(-PAD));
    ctx.set_fill_style_str(PANEL);
    ctx.fill_rect(x0, y0, x1 - x0, y1 - y0);

    // Physics-protected region.
    ctx.set_global_alpha(0.85);
    ctx.set_fill_style_str(CAUSAL_FILL);
    ctx.fill_rect(px(rho_hi), y0, x1 - px(rho_hi), y1 - y0);
    // Flag region at sigma = 0: above the core's flag boundary, for rho < rho_hi.
    let curve = |sigma: f64| -> Vec<(f64, f64)> {
        let end = rho_hi.min(1.0 - 1e-6);
        (0..=80)
            .map(|k| -PAD + (end + PAD) * f64::from(k) / 80.0)
            .map(|r| (px(r), py(flag_boundary(&p, r, sigma).min(1.0 + PAD))))
            .collect()
    };
    let base = curve(0.0);
    ctx.set_fill_style_str(SPURIOUS_FILL);
    ctx.begin_path();
    ctx.move_to(x0, y0);
    for &(x, y) in &base {
        ctx.line_to(x, y);
    }
    ctx.line_to(px(rho_hi.min(1.0)), y0);
    ctx.close_path();
    ctx.fill();
    ctx.set_global_alpha(1.0);

    // Region boundaries.
    ctx.set_line_width(1.4);
    ctx.set_stroke_style_str(SPURIOUS);
    polyline(ctx, &base);
    let sigma_max = state.with_ws(|w| w.sets.iter().map(|s| s.audited.stability.max_sigma()).fold(0.0, f64::max)).unwrap_or(0.0);
    if sigma_max > 0.0 && lambda > 0.0 {
        let _ = ctx.set_line_dash(&js_sys::Array::of2(&4.0.into(), &3.0.into()));
        ctx.set_line_width(1.0);
        polyline(ctx, &curve(sigma_max));
        let _ = ctx.set_line_dash(&js_sys::Array::new());
    }
    ctx.set_line_width(1.2);
    ctx.set_stroke_style_str(CAUSAL);
    line(ctx, (px(rho_hi), y0), (px(rho_hi), y1));
    ctx.set_stroke_style_str(SECONDARY);
    let _ = ctx.set_line_dash(&js_sys::Array::of2(&5.0.into(), &4.0.into()));
    line(ctx, (px(rho_lo), y0), (px(rho_lo), y1));
    let _ = ctx.set_line_dash(&js_sys::Array::new());
}

/// The layer over the regions: grid, ticks, axis titles and the regions'
/// names, which never move. Drawn once (text is the costly part of a
/// redraw), and again only when the browser restores a lost canvas.
fn draw_axes(ctx: &web_sys::CanvasRenderingContext2d) {
    let (x0, x1, y0, y1) = (px(-PAD), px(1.0 + PAD), py(1.0 + PAD), py(-PAD));
    ctx.clear_rect(0.0, 0.0, CSS_W, CSS_H);
    // Grid and axes.
    ctx.set_stroke_style_str(HAIRLINE);
    ctx.set_line_width(0.6);
    ctx.set_font(AXIS_FONT);
    ctx.set_fill_style_str(SECONDARY);
    for k in 0..=5 {
        let v = f64::from(k) * 0.2;
        ctx.begin_path();
        ctx.move_to(px(v), y0);
        ctx.line_to(px(v), y1);
        ctx.move_to(x0, py(v));
        ctx.line_to(x1, py(v));
        ctx.stroke();
        ctx.set_text_align("center");
        let _ = ctx.fill_text(&format!("{v:.1}"), px(v), y1 + 14.0);
        ctx.set_text_align("right");
        let _ = ctx.fill_text(&format!("{v:.1}"), x0 - 6.0, py(v) + 4.0);
    }
    ctx.set_text_align("center");
    let _ = ctx.fill_text("physics prior ρ", f64::midpoint(x0, x1), CSS_H - 6.0);
    ctx.save();
    let _ = ctx.translate(14.0, f64::midpoint(y0, y1));
    let _ = ctx.rotate(-std::f64::consts::FRAC_PI_2);
    let _ = ctx.fill_text("normalised influence I", 0.0, 0.0);
    ctx.restore();

    // The regions' names in the top margin, over their own parts of the
    // rho axis: inside the plot, the agents at I = 1 covered them.
    let label_y = TOP - 7.0;
    ctx.set_fill_style_str(SPURIOUS);
    ctx.set_text_align("left");
    let _ = ctx.fill_text("flag region ↓", x0, label_y);
    ctx.set_fill_style_str(CAUSAL);
    ctx.set_text_align("right");
    let _ = ctx.fill_text("↓ protected: ρ ≥ ρ_hi", x1, label_y);
}

/// The middle layer: every visible agent, batched per category (transparent
/// elsewhere). Redrawn only for a new audit or environment filter.
fn draw_points(ctx: &web_sys::CanvasRenderingContext2d, state: &AppState) -> Vec<Hit> {
    let env = state.settings.get_untracked().env;
    ctx.clear_rect(0.0, 0.0, CSS_W, CSS_H);
    let mut hits = Vec::new();
    state.with_ws_untracked(|w| {
        let mut by_cat: Vec<Vec<(f64, f64)>> = vec![Vec::new(); Category::ALL.len()];
        for row in w.visible(env) {
            let Some((_, scene, frame)) = w.scene(row.flat) else { continue };
            for (k, (a, t)) in frame.agents.iter().zip(&scene.truth).enumerate() {
                let (x, y) = (px(a.physics.rho.clamp(0.0, 1.0)), py(a.influence.clamp(0.0, 1.0)));
                by_cat[t.category.index()].push((x, y));
                hits.push(Hit { x, y, flat: row.flat, agent: k });
            }
        }
        ctx.set_global_alpha(0.55);
        for (c, pts) in Category::ALL.iter().zip(&by_cat) {
            ctx.set_fill_style_str(category_color(*c));
            ctx.begin_path();
            for &(x, y) in pts {
                ctx.move_to(x + 2.6, y);
                let _ = ctx.arc(x, y, 2.6, 0.0, std::f64::consts::TAU);
            }
            ctx.fill();
        }
        ctx.set_global_alpha(1.0);
    });
    hits
}

/// The top layer: rings on the agents the criterion flags, the selection,
/// and the keyboard's cursor. Redrawn on every re-threshold.
fn draw_marks(ctx: &web_sys::CanvasRenderingContext2d, state: &AppState, hits: &[Hit], cursor: Option<Hit>) {
    let sel = state.settings.get_untracked().selection;
    ctx.clear_rect(0.0, 0.0, CSS_W, CSS_H);
    state.with_ws(|w| {
        ctx.set_global_alpha(0.9);
        ctx.set_stroke_style_str(INK);
        ctx.set_line_width(0.9);
        ctx.begin_path();
        for h in hits.iter().filter(|h| w.flags.get(h.flat).and_then(|f| f.get(h.agent)).copied().unwrap_or(false)) {
            ctx.move_to(h.x + 3.6, h.y);
            let _ = ctx.arc(h.x, h.y, 3.6, 0.0, std::f64::consts::TAU);
        }
        ctx.stroke();
        ctx.set_global_alpha(1.0);
    });
    if let Some(h) = hits.iter().find(|h| h.flat == sel.scene && Some(h.agent) == sel.agent) {
        ctx.set_stroke_style_str(ACCENT);
        ctx.set_line_width(2.2);
        ctx.begin_path();
        let _ = ctx.arc(h.x, h.y, 7.5, 0.0, std::f64::consts::TAU);
        ctx.stroke();
    }
    if let Some(h) = cursor {
        ctx.set_stroke_style_str(INK);
        ctx.set_line_width(1.5);
        let _ = ctx.set_line_dash(&js_sys::Array::of2(&2.0.into(), &2.0.into()));
        ctx.begin_path();
        let _ = ctx.arc(h.x, h.y, 10.5, 0.0, std::f64::consts::TAU);
        ctx.stroke();
        let _ = ctx.set_line_dash(&js_sys::Array::new());
    }
}

/// The point the keyboard's cursor moves to from `from` (an index into
/// `hits`) by `key`, in left-to-right order (rho, then influence); `None`
/// for a key that does not move it. From no point, every key starts at the
/// first.
fn step_cursor(hits: &[Hit], from: Option<usize>, key: &str) -> Option<usize> {
    use std::cmp::Ordering;
    // Left to right, then top to bottom, then drawn order: a total order,
    // walked by linear scans (a sort would cost the page's wasm more).
    let order = |a: usize, b: usize| hits[a].x.total_cmp(&hits[b].x).then(hits[a].y.total_cmp(&hits[b].y)).then(a.cmp(&b));
    let extreme = |wanted: Ordering| (0..hits.len()).reduce(|best, i| if order(i, best) == wanted { i } else { best });
    let first = extreme(Ordering::Less)?;
    match key {
        "Home" => return Some(first),
        "End" => return extreme(Ordering::Greater),
        _ => {}
    }
    let Some(at) = from.filter(|&f| f < hits.len()) else {
        return matches!(key, "ArrowRight" | "ArrowDown" | "ArrowLeft" | "ArrowUp").then_some(first);
    };
    // The nearest point on the `side` of `at`, or `at` itself at an end.
    let neighbour = |side: Ordering| {
        (0..hits.len())
            .filter(|&i| order(i, at) == side)
            .reduce(|best, i| if order(i, best) == side.reverse() { i } else { best })
            .unwrap_or(at)
    };
    match key {
        "ArrowRight" | "ArrowDown" => Some(neighbour(Ordering::Greater)),
        "ArrowLeft" | "ArrowUp" => Some(neighbour(Ordering::Less)),
        _ => None,
    }
}

fn polyline(ctx: &web_sys::CanvasRenderingContext2d, pts: &[(f64, f64)]) {
    ctx.begin_path();
    for (k, &(x, y)) in pts.iter().enumerate() {
        if k == 0 {
            ctx.move_to(x, y);
        } else {
            ctx.line_to(x, y);
        }
    }
    ctx.stroke();
}

fn line(ctx: &web_sys::CanvasRenderingContext2d, a: (f64, f64), b: (f64, f64)) {
    ctx.begin_path();
    ctx.move_to(a.0, a.1);
    ctx.line_to(b.0, b.1);
    ctx.stroke();
}

fn context(canvas: &web_sys::HtmlCanvasElement) -> Option<web_sys::CanvasRenderingContext2d> {
    let dpr = web_sys::window().map_or(1.0, |w| w.device_pixel_ratio()).max(1.0);
    let (w, h) = ((CSS_W * dpr).round() as u32, (CSS_H * dpr).round() as u32);
    if canvas.width() != w || canvas.height() != h {
        canvas.set_width(w);
        canvas.set_height(h);
    }
    let ctx = canvas.get_context("2d").ok()??.dyn_into::<web_sys::CanvasRenderingContext2d>().ok()?;
    let _ = ctx.set_transform(dpr, 0.0, 0.0, dpr, 0.0, 0.0);
    Some(ctx)
}

fn nearest(hits: &[Hit], x: f64, y: f64) -> Option<Hit> {
    hits.iter().map(|h| (h, (h.x - x).hypot(h.y - y))).filter(|(_, d)| *d <= PICK_PX).min_by(|a, b| a.1.total_cmp(&b.1)).map(|(h, _)| *h)
}

#[component]
pub fn Plane(state: AppState) -> impl IntoView {
    let (regions, axes, points, marks) = (
        NodeRef::<leptos::html::Canvas>::new(),
        NodeRef::<leptos::html::Canvas>::new(),
        NodeRef::<leptos::html::Canvas>::new(),
        NodeRef::<leptos::html::Canvas>::new(),
    );
    let hits = StoredValue::new(Vec::<Hit>::new());
    let drawn_points = RwSignal::new(0_u64);
    // Bumped when the browser gives back a canvas it had lost (a GPU process
    // restart clears 2D canvases too): every layer is drawn again.
    let restored = RwSignal::new(0_u64);
    #[cfg(target_arch = "wasm32")]
    Effect::new(move |listening: Option<bool>| {
        if listening == Some(true) {
            return true;
        }
        let (Some(a), Some(b), Some(c), Some(d)) = (regions.get(), axes.get(), points.get(), marks.get()) else { return false };
        let redraw = wasm_bindgen::closure::Closure::<dyn Fn()>::new(move || {
            let _ = restored.try_update(|n| *n += 1);
        });
        for canvas in [a, b, c, d] {
            let _ = canvas.add_event_listener_with_callback("contextrestored", redraw.as_ref().unchecked_ref());
        }
        redraw.forget(); // lives as long as the canvases
        true
    });
    let hover = RwSignal::new(String::new());
    // The keyboard's cursor: an index into `hits`, dropped when they are redrawn.
    let cursor = RwSignal::new(None::<usize>);
    let params = Memo::new(move |_| state.settings.get().params);
    let env = Memo::new(move |_| state.settings.get().env);
    let selection = Memo::new(move |_| state.settings.get().selection);
    Effect::new(move |_| {
        params.track();
        restored.track();
        state.generation.track();
        if let Some(c) = regions.get()
            && let Some(ctx) = context(&c)
        {
            draw_regions(&ctx, &state);
        }
    });
    Effect::new(move |_| {
        restored.track();
        if let Some(c) = axes.get()
            && let Some(ctx) = context(&c)
        {
            draw_axes(&ctx);
        }
    });
    Effect::new(move |_| {
        env.track();
        restored.track();
        state.generation.track();
        if let Some(c) = points.get()
            && let Some(ctx) = context(&c)
        {
            hits.set_value(draw_points(&ctx, &state));
            cursor.set(None);
            drawn_points.update(|n| *n += 1);
        }
    });
    Effect::new(move |_| {
        state.revision.track();
        drawn_points.track();
        selection.track();
        let at = cursor.get();
        if let Some(c) = marks.get()
            && let Some(ctx) = context(&c)
        {
            hits.with_value(|h| draw_marks(&ctx, &state, h, at.and_then(|i| h.get(i).copied())));
        }
    });
    let at = move |ev: &web_sys::MouseEvent| -> Option<Hit> {
        let c = marks.get()?;
        let r = c.get_bounding_client_rect();
        let (x, y) = (f64::from(ev.client_x()) - r.left(), f64::from(ev.client_y()) - r.top());
        let scale = CSS_W / r.width().max(1.0);
        hits.with_value(|h| nearest(h, x * scale, y * scale))
    };
    let describe = move |h: Hit| -> String {
        state
            .with_ws(|w| {
                let (set, scene, frame) = w.scene(h.flat)?;
                let (a, t) = (frame.agents.get(h.agent)?, scene.truth.get(h.agent)?);
                Some(format!(
                    "{} · seed {} scene {} agent {} · ρ = {:.2}, I = {:.2}, PCR = {:.2}",
                    t.category.name(),
                    set.seed,
                    scene.id,
                    h.agent,
                    a.physics.rho,
                    a.influence,
                    a.pcr
                ))
            })
            .flatten()
            .unwrap_or_default()
    };
    let n_points = Memo::new(move |_| state.with_ws(|w| w.visible(env.get()).map(|r| r.agents).sum::<usize>()).unwrap_or(0));
    view! {
        <section class="panel plane" aria-labelledby="plane-title">
            <header>
                <h2 id="plane-title">"Influence–physics plane"</h2>
                <p class="sub">
                    {move || {
                        let p = params.get();
                        format!("{} agents · θ = {:.2}, ρ_lo = {:.2}, ρ_hi = {:.2}, λ = {:.2} · click a point (or arrow keys, Enter) to open its scene",
                            n_points.get(), p.theta(), p.rho_lo(), p.rho_hi(), p.lambda())
                    }}
                </p>
            </header>
            <div
                class="layers"
                id="plane-canvas"
                role="application"
                tabindex="0"
                aria-roledescription="plot"
                aria-label="Every agent at its physics prior (x) and normalised influence (y), with the PCR flag region and the physics-protected region. Arrow keys step through the points, Enter opens one"
                aria-describedby="plane-hover"
                style=format!("width:{CSS_W}px;height:{CSS_H}px")
                on:click=move |ev| {
                    if let Some(h) = at(&ev) {
                        state.change(|s| s.selection = Selection { scene: h.flat, agent: Some(h.agent) });
                    }
                }
                on:mousemove=move |ev| hover.set(at(&ev).map(describe).unwrap_or_default())
                on:keydown=move |ev: web_sys::KeyboardEvent| {
                    let key = ev.key();
                    if key == "Enter" || key == " " {
                        if let Some(h) = cursor.get_untracked().and_then(|i| hits.with_value(|h| h.get(i).copied())) {
                            ev.prevent_default();
                            state.change(|s| s.selection = Selection { scene: h.flat, agent: Some(h.agent) });
                        }
                        return;
                    }
                    let Some(next) = hits.with_value(|h| step_cursor(h, cursor.get_untracked(), &key)) else { return };
                    // The arrows move the cursor, not the page.
                    ev.prevent_default();
                    cursor.set(Some(next));
                    if let Some(h) = hits.with_value(|h| h.get(next).copied()) {
                        hover.set(describe(h));
                    }
                }
            >
                <canvas node_ref=regions style=format!("width:{CSS_W}px;height:{CSS_H}px")></canvas>
                <canvas node_ref=axes style=format!("width:{CSS_W}px;height:{CSS_H}px")></canvas>
                <canvas node_ref=points style=format!("width:{CSS_W}px;height:{CSS_H}px")></canvas>
                <canvas node_ref=marks style=format!("width:{CSS_W}px;height:{CSS_H}px")></canvas>
            </div>
            <p class="hover" id="plane-hover" aria-live="polite">{move || hover.get()}</p>
            <ul class="legend">
                {Category::ALL
                    .iter()
                    .map(|c| view! { <li><span class="dot" style=format!("background:{}", category_color(*c))></span>{c.name()}</li> })
                    .collect_view()}
                <li><span class="dot ring"></span>"flagged by the criterion"</li>
                <li><span class="swatch" style=format!("background:{SPURIOUS_FILL};border-color:{SPURIOUS}")></span>"PCR flag region (σ = 0; dashed: largest σ)"</li>
                <li><span class="swatch" style=format!("background:{CAUSAL_FILL};border-color:{CAUSAL}")></span>"physics-protected"</li>
            </ul>
        </section>
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    fn hit(x: f64, y: f64, agent: usize) -> Hit {
        Hit { x, y, flat: 0, agent }
    }

    #[test]
    fn the_keyboard_cursor_walks_the_points_left_to_right_and_stops_at_the_ends() {
        // Drawn order is not left-to-right; at equal rho the higher influence comes first.
        let hits = [hit(300.0, 100.0, 0), hit(100.0, 200.0, 1), hit(300.0, 50.0, 2), hit(200.0, 10.0, 3)];
        let walk = |from, key| step_cursor(&hits, from, key).map(|i| hits[i].agent);
        assert_eq!(walk(None, "ArrowRight"), Some(1), "from no point, the leftmost");
        assert_eq!(walk(None, "ArrowLeft"), Some(1));
        assert_eq!(walk(Some(1), "ArrowRight"), Some(3));
        assert_eq!(walk(Some(3), "ArrowDown"), Some(2), "y 50 is higher on the plot than y 100");
        assert_eq!(walk(Some(2), "ArrowRight"), Some(0));
        assert_eq!(walk(Some(0), "ArrowRight"), Some(0), "the last point stays");
        assert_eq!(walk(Some(1), "ArrowLeft"), Some(1), "the first point stays");
        assert_eq!(walk(Some(0), "ArrowUp"), Some(2));
        assert_eq!((walk(Some(2), "Home"), walk(Some(1), "End"), walk(None, "End")), (Some(1), Some(0), Some(0)));
        assert_eq!(walk(Some(9), "ArrowRight"), Some(1), "a cursor from points drawn before starts again");
        assert_eq!(walk(Some(2), "a"), None, "other keys do not move it");
        assert_eq!(step_cursor(&[], None, "ArrowRight"), None, "no points, no cursor");
    }
}
