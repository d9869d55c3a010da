//! The scene view: the selected scene before and after TCM, drawn by the
//! wgpu renderer (`gpu.rs`, wasm32 only) from `scene_geom::build`, and
//! redrawn only when the frame changes. A renderer whose device is lost
//! (headless Chromium's SwiftShader WebGPU, at its first canvas frame) is
//! replaced by a WebGL2 one on a fresh canvas. The canvas says which
//! backend draws it (`data-backend`), how many frames it has drawn
//! (`data-frames`) and each backend's self-check (`data-selftest-*`), for
//! the tests.

use leptos::prelude::*;

use crate::gfx::scene_geom::{CSS_H, CSS_W, SceneFrame, build};
use crate::state::workbench::AppState;
use cadet_report::palette::{ACCENT, BENIGN_FILL, CAUSAL, HAIRLINE, INK, SPURIOUS, role_colors};

/// The frame for the current selection, if there is a workspace.
pub fn current_frame(state: &AppState) -> Option<SceneFrame> {
    let sel = state.settings.get().selection;
    state
        .with_ws(|w| {
            let (_, scene, frame) = w.scene(sel.scene)?;
            let detail = w.detail(sel.scene)?;
            Some(build(scene, frame, &detail, sel.agent))
        })
        .flatten()
}

/// The same, without subscribing the caller to anything.
pub fn current_frame_untracked(state: &AppState) -> Option<SceneFrame> {
    leptos::prelude::untrack(|| current_frame(state))
}

#[cfg(target_arch = "wasm32")]
mod renderer {
    use std::cell::RefCell;

    use super::{AppState, SceneFrame};
    use crate::gfx::gpu::Renderer;
    use crate::web;
    use leptos::prelude::*;

    thread_local! {
        static RENDERER: RefCell<Option<Renderer>> = const { RefCell::new(None) };
    }

    /// Starts a renderer on `canvas` (the `generation`-th; WebGPU is tried on
    /// the first only); `ready` is set once it can draw, and `ended` to
    /// `generation` if it cannot start or its device is lost later.
    pub fn start(
        state: AppState,
        canvas: web_sys::HtmlCanvasElement,
        generation: u32,
        ready: RwSignal<bool>,
        ended: RwSignal<Option<u32>>,
    ) {
        leptos::task::spawn_local(async move {
            // `try_set`: the page may be gone by the time a device is lost (tests unmount it).
            let on_lost = move || {
                let _ = ended.try_set(Some(generation));
            };
            match Renderer::new(canvas, generation == 0, on_lost).await {
                Ok(r) => {
                    let after = if generation > 0 { " (after a WebGPU device loss)" } else { "" };
                    state.backend.set(format!("{}{after}", r.backend));
                    RENDERER.with(|cell| *cell.borrow_mut() = Some(r));
                    expose_probe(state);
                    ready.set(true);
                }
                Err(e) => {
                    log::warn!("scene view: {e}");
                    state.backend.set(format!("unavailable ({e})"));
                    ended.set(Some(generation));
                }
            }
        });
    }

    /// Drops the renderer (its device is gone).
    pub fn stop() {
        RENDERER.with(|cell| cell.borrow_mut().take());
    }

    /// "WebGPU" or "WebGL2", while a renderer runs.
    pub fn backend() -> Option<&'static str> {
        RENDERER.with(|cell| cell.borrow().as_ref().map(|r| r.backend))
    }

    /// Renders; `Some(ms)` when a frame was drawn.
    pub fn draw(frame: &SceneFrame) -> Option<f64> {
        RENDERER.with(|cell| {
            let mut r = cell.borrow_mut();
            let r = r.as_mut()?;
            let t0 = web::now_ms();
            match r.render(frame) {
                Ok(()) => Some(web::now_ms() - t0),
                Err(e) => {
                    log::warn!("scene view: {e}");
                    None
                }
            }
        })
    }

    /// Renders `frame` offscreen through the same pipelines, reads it back
    /// through a GPU buffer and counts its non-background pixels.
    pub async fn offscreen_painted(frame: &SceneFrame) -> Option<u32> {
        let (buffer, pitch) = RENDERER.with(|c| c.borrow_mut().as_mut().filter(|r| !r.is_lost()).map(|r| r.offscreen(frame)))?;
        let done = std::rc::Rc::new(std::cell::Cell::new(None));
        let flag = done.clone();
        buffer.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            if let Err(e) = &r {
                log::warn!("scene readback: {e}");
            }
            flag.set(Some(r.is_ok()));
        });
        for _ in 0..500 {
            RENDERER.with(|c| c.borrow().as_ref().map(Renderer::poll));
            if done.get().is_some() {
                break;
            }
            web::next_macrotask().await;
        }
        if done.get() != Some(true) {
            return None;
        }
        let n = match buffer.slice(..).get_mapped_range() {
            Ok(bytes) => RENDERER.with(|c| c.borrow().as_ref().map(|r| r.count_painted(&bytes, pitch))),
            Err(_) => None,
        };
        buffer.unmap();
        n
    }

    /// `window.cadetScenePainted()`: a promise of `{canvas, offscreen}`,
    /// the non-background pixels of the current frame read off the canvas
    /// in the same task (a quarter-size sample) and of the same frame
    /// rendered offscreen (full size). The tests' check that the scene view
    /// drew.
    pub fn expose_probe(state: AppState) {
        use wasm_bindgen::prelude::*;
        let probe = Closure::<dyn Fn() -> js_sys::Promise>::new(move || {
            wasm_bindgen_futures::future_to_promise(async move {
                let out = js_sys::Object::new();
                let Some(frame) = super::current_frame_untracked(&state) else { return Ok(out.into()) };
                let canvas = draw(&frame).and_then(|_| RENDERER.with(|c| c.borrow().as_ref().and_then(Renderer::painted_pixels)));
                let _ = js_sys::Reflect::set(&out, &"canvas".into(), &canvas.unwrap_or(0).into());
                if let Some(n) = offscreen_painted(&frame).await {
                    let _ = js_sys::Reflect::set(&out, &"offscreen".into(), &n.into());
                }
                Ok(out.into())
            })
        });
        if let Some(w) = web_sys::window() {
            let _ = js_sys::Reflect::set(&w, &JsValue::from_str("cadetScenePainted"), probe.as_ref());
        }
        probe.forget();
    }

    pub fn png(frame: &SceneFrame) -> Option<String> {
        draw(frame)?;
        RENDERER.with(|cell| cell.borrow().as_ref().and_then(Renderer::png_data_url))
    }
}

/// The PNG's file name (without extension): the scene and what decided its
/// flags, e.g. `cadet-scene_seed0_scene336_pcr_theta0.5_null`.
#[cfg(target_arch = "wasm32")]
fn png_stem(state: &AppState) -> String {
    let s = state.settings.get_untracked();
    let scene = state
        .with_ws_untracked(|w| w.scene(s.selection.scene).map(|(set, scene, _)| format!("seed{}_scene{}", set.seed, scene.id)))
        .flatten()
        .unwrap_or_else(|| format!("scene{}", s.selection.scene));
    let agent = s.selection.agent.map(|a| format!("_agent{a}")).unwrap_or_default();
    let key = s.gen_key();
    format!(
        "cadet-scene_{}_noise{}_{scene}{agent}_{}_theta{}_{}",
        key.planner.name(),
        key.noise,
        s.criterion.name(),
        s.params.theta(),
        s.removal.name()
    )
}

/// Renders the current frame now and offers it as a PNG download.
pub fn export_png(state: &AppState) {
    #[cfg(target_arch = "wasm32")]
    match current_frame_untracked(state).and_then(|frame| renderer::png(&frame)) {
        Some(url) => crate::web::download_url(&format!("{}.png", png_stem(state)), &url),
        None => state.notices.update(|n| {
            n.push(crate::state::settings::Notice(format!("no scene PNG: the scene view cannot draw ({})", state.backend.get_untracked())));
        }),
    }
    #[cfg(not(target_arch = "wasm32"))]
    let _ = state;
}

/// Canvases (renderers) the scene view tries before it gives up.
#[cfg(target_arch = "wasm32")]
const MAX_CANVASES: u32 = 4;
/// Pause before the next renderer starts.
#[cfg(target_arch = "wasm32")]
const RESTART_PAUSE_MS: u64 = 300;

#[component]
pub fn SceneView(state: AppState) -> impl IntoView {
    let canvas = NodeRef::<leptos::html::Canvas>::new();
    // A renderer that cannot start, or whose device is lost, is replaced by
    // a WebGL2 one on a fresh canvas (a canvas keeps the first context it
    // gave out), after a pause in which a crashed GPU process can come back.
    // `generation` counts the canvases, `ended` names the one that stopped.
    let generation = RwSignal::new(0_u32);
    let ended = RwSignal::new(None::<u32>);
    let ready = RwSignal::new(false);
    let frames = RwSignal::new(0_u64);
    let vmax = RwSignal::new(0.0_f64);
    // Each backend's first frame is first rendered offscreen and read back
    // (its self-check: non-background pixels, shown as `data-selftest-*`).
    let selftest_webgpu = RwSignal::new(String::new());
    let selftest_webgl2 = RwSignal::new(String::new());
    // The frame on the canvas: a change that leaves it as it is (most slider
    // steps, for the one scene shown) costs no GPU work and no repaint.
    let shown = StoredValue::new(None::<SceneFrame>);
    #[cfg(target_arch = "wasm32")]
    {
        Effect::new(move |prev: Option<Option<web_sys::HtmlCanvasElement>>| {
            let c = canvas.get();
            if let Some(el) = &c
                && prev.flatten().as_ref() != Some(el)
            {
                renderer::start(state, el.clone(), generation.get_untracked(), ready, ended);
            }
            c
        });
        Effect::new(move |_| {
            let Some(g) = ended.get() else { return };
            if g != generation.get_untracked() {
                return;
            }
            let was = renderer::backend();
            renderer::stop();
            ready.set(false);
            shown.set_value(None);
            frames.set(0); // `data-frames` counts the current canvas's frames
            if g + 1 >= MAX_CANVASES {
                return; // the backend line says why the last one ended
            }
            if let Some(backend) = was {
                state.backend.set(format!("{backend} device lost; starting WebGL2"));
            }
            leptos::prelude::set_timeout(
                move || {
                    let _ = generation.try_set(g + 1);
                },
                std::time::Duration::from_millis(RESTART_PAUSE_MS),
            );
        });
    }
    #[cfg(not(target_arch = "wasm32"))]
    let _ = (ended, &selftest_webgpu, &selftest_webgl2);
    let selection = Memo::new(move |_| state.settings.get().selection);
    // Redraw on the next animation frame (coalesced), off the input's path:
    // a slider move updates the plane and tables first.
    let queued = StoredValue::new(false);
    Effect::new(move |_| {
        if !ready.get() {
            return;
        }
        state.revision.track();
        selection.track();
        if queued.get_value() {
            return;
        }
        queued.set_value(true);
        request_animation_frame(move || {
            queued.set_value(false);
            let Some(frame) = current_frame_untracked(&state) else { return };
            if vmax.get_untracked() != frame.vmax {
                vmax.set(frame.vmax);
            }
            if shown.with_value(|s| s.as_ref() == Some(&frame)) {
                return;
            }
            #[cfg(target_arch = "wasm32")]
            {
                let show = move |frame: SceneFrame| {
                    if let Some(ms) = renderer::draw(&frame) {
                        state.timings.update(|t| t.render_ms = Some(ms));
                        frames.update(|n| *n += 1);
                        shown.set_value(Some(frame));
                    }
                };
                let selftest = match renderer::backend() {
                    Some("WebGPU") => selftest_webgpu,
                    _ => selftest_webgl2,
                };
                if selftest.get_untracked().is_empty() {
                    selftest.set(String::from("running"));
                    leptos::task::spawn_local(async move {
                        let n = renderer::offscreen_painted(&frame).await;
                        selftest.set(n.map_or_else(|| String::from("failed"), |n| n.to_string()));
                        show(frame);
                    });
                } else {
                    show(frame);
                }
            }
            #[cfg(not(target_arch = "wasm32"))]
            let _ = (frame, frames);
        });
    });
    let title = move || {
        let sel = selection.get();
        state
            .with_ws(|w| w.scene(sel.scene).map(|(set, s, _)| format!("seed {} · scene {} · {}", set.seed, s.id, s.environment.name())))
            .flatten()
            .unwrap_or_default()
    };
    let swatch = |stroke: &str, fill: &str| format!("background:{fill};border-color:{stroke}");
    let (cs, cf) = role_colors(cadet_core::bench::spurgen::Role::Causal);
    let (bs, bf) = role_colors(cadet_core::bench::spurgen::Role::Benign);
    let (ss, sf) = role_colors(cadet_core::bench::spurgen::Role::Spurious);
    view! {
        <section class="panel scene-view" aria-labelledby="scene-title">
            <header>
                <h2 id="scene-title">"Scene"</h2>
                <p class="sub">{title}" · bird's-eye, ego frame, x forward (up), grid 10 m"</p>
            </header>
            <div class="panel-titles" style=format!("width:{CSS_W}px")>
                <span>"(a) before TCM — base plan"</span>
                <span>"(b) after TCM — flagged agents masked"</span>
            </div>
            // A new element for each renderer (see `generation`): keyed, so
            // it is replaced, not patched in place.
            <For each=move || [generation.get()] key=|g| *g let:_g>
                <canvas
                    id="scene-canvas"
                    node_ref=canvas
                    role="img"
                    aria-label="The selected scene before and after test-time causal masking, with the functional-sensitivity heatmap"
                    data-backend=move || state.backend.get()
                    data-frames=move || frames.get().to_string()
                    data-selftest-webgpu=move || selftest_webgpu.get()
                    data-selftest-webgl2=move || selftest_webgl2.get()
                    style=format!("width:{CSS_W}px;height:{CSS_H}px")
                ></canvas>
            </For>
            <p class="renderer" id="renderer">"renderer: "{move || state.backend.get()}</p>
            <ul class="legend">
                <li><span class="swatch" style=swatch(cs, cf)></span>"causal"</li>
                <li><span class="swatch" style=swatch(bs, bf)></span>"benign"</li>
                <li><span class="swatch" style=swatch(ss, sf)></span>"spurious"</li>
                <li><span class="mark flag" style=format!("color:{SPURIOUS}")>"✕"</span>"flagged (masked by TCM)"</li>
                <li><span class="mark protect" style=format!("color:{CAUSAL}")>"◯"</span>"protected (ρ ≥ ρ_hi)"</li>
                <li><span class="line" style=format!("background:{INK}")></span>"base plan"</li>
                <li><span class="line dashed" style=format!("color:{ACCENT}")></span>"TCM plan"</li>
                <li><span class="swatch" style=swatch(HAIRLINE, BENIGN_FILL)></span>"corridor |y| ≤ 2 m"</li>
            </ul>
            <div class="colorbar">
                <span class="sub">"relative plan change when ablated"</span>
                <div class="ramp"></div>
                <div class="ticks"><span>"0"</span><span>{move || format!("{:.2}", vmax.get())}</span></div>
            </div>
        </section>
    }
}
