//! The scene view: the selected scene before and after TCM, drawn by the
//! wgpu renderer (`gpu.rs`, wasm32 only) from `scene_geom::build`. The
//! canvas says which backend drew it (`data-backend`) and how many frames
//! it has drawn (`data-frames`), for the tests.

use leptos::prelude::*;

use crate::app::AppState;
use crate::palette::{ACCENT, BENIGN_FILL, CAUSAL, HAIRLINE, INK, SPURIOUS, role_colors};
use crate::views::scene_geom::{CSS_H, CSS_W, SceneFrame, build};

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
    use crate::views::gpu::Renderer;
    use crate::web;
    use leptos::prelude::*;

    thread_local! {
        static RENDERER: RefCell<Option<Renderer>> = const { RefCell::new(None) };
    }

    pub fn start(state: AppState, canvas: web_sys::HtmlCanvasElement, ready: RwSignal<bool>) {
        leptos::task::spawn_local(async move {
            match Renderer::new(canvas).await {
                Ok(r) => {
                    state.backend.set(r.backend.to_string());
                    BACKEND.with(|b| b.set(Some(state.backend)));
                    RENDERER.with(|cell| *cell.borrow_mut() = Some(r));
                    expose_probe(state);
                    ready.set(true);
                }
                Err(e) => {
                    log::warn!("scene view: {e}");
                    state.backend.set(format!("unavailable ({e})"));
                }
            }
        });
    }

    thread_local! {
        static BACKEND: std::cell::Cell<Option<RwSignal<String>>> = const { std::cell::Cell::new(None) };
    }

    /// Says on the page that the device is gone.
    fn state_backend_lost() {
        if let Some(b) = BACKEND.with(std::cell::Cell::get) {
            b.try_update(|s| {
                if !s.ends_with("(device lost)") {
                    s.push_str(" (device lost)");
                }
            });
        }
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
                    if crate::views::gpu::device_lost() {
                        state_backend_lost();
                    }
                    None
                }
            }
        })
    }

    /// Renders `frame` offscreen through the same pipelines, reads it back
    /// through a GPU buffer and counts its non-background pixels.
    pub async fn offscreen_painted(frame: &SceneFrame) -> Option<u32> {
        if crate::views::gpu::device_lost() {
            return None;
        }
        let (buffer, pitch) = RENDERER.with(|c| c.borrow_mut().as_mut().map(|r| r.offscreen(frame)))?;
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
    /// drew. (Headless Chromium's SwiftShader WebGPU loses the device once a
    /// canvas frame is presented, so there only the first frame's
    /// self-check, `data-selftest`, can read pixels back.)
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

/// Renders the current frame now and offers it as a PNG download.
pub fn export_png(state: &AppState) {
    #[cfg(target_arch = "wasm32")]
    match current_frame_untracked(state).and_then(|frame| renderer::png(&frame)) {
        Some(url) => {
            let s = state.settings.get_untracked();
            crate::web::download_url(&format!("cadet-scene-seed{}-{}.png", s.seed, s.selection.scene), &url);
        }
        None => state.notices.update(|n| {
            n.push(crate::settings::Notice(format!("no scene PNG: the scene view cannot draw ({})", state.backend.get_untracked())));
        }),
    }
    #[cfg(not(target_arch = "wasm32"))]
    let _ = state;
}

#[component]
pub fn SceneView(state: AppState) -> impl IntoView {
    let canvas = NodeRef::<leptos::html::Canvas>::new();
    let ready = RwSignal::new(false);
    let frames = RwSignal::new(0_u64);
    let vmax = RwSignal::new(0.0_f64);
    #[cfg(target_arch = "wasm32")]
    Effect::new(move |started: Option<bool>| {
        if started == Some(true) {
            return true;
        }
        let Some(c) = canvas.get() else { return false };
        renderer::start(state, c, ready);
        true
    });
    // Redraw on the next animation frame (coalesced), off the input's path:
    // a slider move updates the plane and tables first.
    let queued = StoredValue::new(false);
    // The first frame is first rendered offscreen and read back (the
    // renderer's self-check, shown as `data-selftest`), then drawn.
    let checked = StoredValue::new(false);
    let selftest = RwSignal::new(String::new());
    Effect::new(move |_| {
        if !ready.get() {
            return;
        }
        state.revision.track();
        state.settings.track();
        if queued.get_value() {
            return;
        }
        queued.set_value(true);
        request_animation_frame(move || {
            queued.set_value(false);
            let Some(frame) = current_frame_untracked(&state) else { return };
            vmax.set(frame.vmax);
            #[cfg(target_arch = "wasm32")]
            {
                let show = move |frame: SceneFrame| {
                    if let Some(ms) = renderer::draw(&frame) {
                        state.timings.update(|t| t.render_ms = Some(ms));
                        frames.update(|n| *n += 1);
                    }
                };
                if checked.get_value() {
                    show(frame);
                } else {
                    checked.set_value(true);
                    leptos::task::spawn_local(async move {
                        let n = renderer::offscreen_painted(&frame).await;
                        selftest.set(n.map_or_else(|| String::from("failed"), |n| n.to_string()));
                        show(frame);
                    });
                }
            }
            #[cfg(not(target_arch = "wasm32"))]
            let _ = (frame, checked, selftest, frames);
        });
    });
    let title = move || {
        let sel = state.settings.get().selection;
        state
            .with_ws(|w| w.scene(sel.scene).map(|(set, s, _)| format!("seed {} · scene {} · {}", set.seed, s.id, s.environment.name())))
            .flatten()
            .unwrap_or_default()
    };
    let swatch = |stroke: &str, fill: &str| format!("background:{fill};border-color:{stroke}");
    let (cs, cf) = role_colors(cadet_core::spurgen::Role::Causal);
    let (bs, bf) = role_colors(cadet_core::spurgen::Role::Benign);
    let (ss, sf) = role_colors(cadet_core::spurgen::Role::Spurious);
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
            <canvas
                id="scene-canvas"
                node_ref=canvas
                role="img"
                aria-label="The selected scene before and after test-time causal masking, with the functional-sensitivity heatmap"
                data-backend=move || state.backend.get()
                data-frames=move || frames.get().to_string()
                data-selftest=move || selftest.get()
                style=format!("width:{CSS_W}px;height:{CSS_H}px")
            ></canvas>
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
