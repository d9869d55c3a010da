//! The page's state and the one place that decides what a settings change
//! costs: a new generate-and-audit (chunked, with progress), a re-threshold
//! of the kept audits, and a new bench report (in the worker).

use std::sync::Arc;

use leptos::prelude::*;

use crate::state::bench::BenchView;
use crate::state::settings::{GenKey, Notice, Settings};
use crate::state::workspace::{Generator, SortKey, Workspace};
use crate::web;

/// Scenes audited per chunk before the page yields to the event loop.
pub const CHUNK_SCENES: usize = 200;

/// Quiet time before the settings go to the URL.
const URL_QUIET_MS: u64 = 250;

/// The live tables' state.
#[derive(Debug, Clone, PartialEq)]
pub enum BenchState {
    Waiting,
    Running { command: String },
    Done { view: Arc<BenchView>, ms: f64, command: String, in_worker: bool },
    Failed(String),
}

/// What the footer reports.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Timings {
    /// Input event to the updated page (plane, flags, list, quality table).
    pub rethreshold_ms: Option<f64>,
    /// The core's share of that: `Workspace::rescore` alone.
    pub rescore_ms: Option<f64>,
    /// Generate and audit of the whole set, chunks and yields included.
    pub generate_ms: Option<f64>,
    /// The same, audit work only (no yields).
    pub audit_ms: Option<f64>,
    pub generate_scenes: usize,
    pub agents: usize,
    pub render_ms: Option<f64>,
}

/// How the bench report is computed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BenchMode {
    /// In a Web Worker loaded from this URL (the built page).
    Worker(String),
    /// On the main thread after a yield (tests, or when the worker fails).
    MainThread,
}

/// Every signal of the page; `Copy`, so views take it by value.
#[derive(Debug, Clone, Copy)]
pub struct AppState {
    pub settings: RwSignal<Settings>,
    pub notices: RwSignal<Vec<Notice>>,
    pub ws: StoredValue<Option<Workspace>>,
    /// Bumped whenever the workspace's content changes.
    pub revision: RwSignal<u64>,
    /// Bumped when a new audit replaces the workspace (new points, new sigma).
    pub generation: RwSignal<u64>,
    /// `Some(fraction)` while a generate-and-audit runs.
    pub progress: RwSignal<Option<f64>>,
    pub timings: RwSignal<Timings>,
    pub bench: RwSignal<BenchState>,
    pub sort: RwSignal<SortKey>,
    /// The scene view's renderer ("WebGPU", "WebGL2", or why there is none).
    pub backend: RwSignal<String>,
    /// No scene in the URL: open the scene TCM corrects most once audited.
    pub auto_select: StoredValue<bool>,
    /// `performance.now()` of the input event being handled.
    pub input_at: StoredValue<Option<f64>>,
    /// Decoded sizes of the bench worker's wasm, as the worker reports them.
    pub worker_wasm: RwSignal<Vec<(String, f64)>>,
    gen_token: StoredValue<u64>,
    /// Bumped by every settings change; the URL is written once it stops moving.
    url_token: StoredValue<u64>,
    /// The key of the generation in flight.
    gen_key: StoredValue<Option<GenKey>>,
}

impl AppState {
    pub fn new(settings: Settings, notices: Vec<Notice>) -> Self {
        Self {
            settings: RwSignal::new(settings),
            notices: RwSignal::new(notices),
            ws: StoredValue::new(None),
            revision: RwSignal::new(0),
            generation: RwSignal::new(0),
            progress: RwSignal::new(Some(0.0)),
            timings: RwSignal::new(Timings::default()),
            bench: RwSignal::new(BenchState::Waiting),
            sort: RwSignal::new(SortKey::Correction),
            backend: RwSignal::new(String::from("starting")),
            auto_select: StoredValue::new(false),
            input_at: StoredValue::new(None),
            worker_wasm: RwSignal::new(Vec::new()),
            gen_token: StoredValue::new(0),
            url_token: StoredValue::new(0),
            gen_key: StoredValue::new(None),
        }
    }

    /// Changes the settings from an input event (timed for the footer).
    pub fn change(&self, f: impl FnOnce(&mut Settings)) {
        self.input_at.set_value(Some(web::now_ms()));
        self.settings.update(f);
    }

    /// Reads the workspace (tracking `revision`).
    pub fn with_ws<U>(&self, f: impl FnOnce(&Workspace) -> U) -> Option<U> {
        self.revision.track();
        self.ws.with_value(|w| w.as_ref().map(f))
    }

    /// Writes the settings to the URL once they have not changed for
    /// `URL_QUIET_MS`: `history.replaceState` costs milliseconds (browsers
    /// throttle it), so a slider drag writes the URL once, after the drag,
    /// instead of stealing time from the updates during it.
    fn write_url_soon(&self) {
        let token = self.url_token.get_value() + 1;
        self.url_token.set_value(token);
        let state = *self;
        leptos::prelude::set_timeout(
            move || {
                // A later change has its own timer; the page may have been unmounted meanwhile (tests).
                if state.url_token.try_get_value() != Some(token) {
                    return;
                }
                if let Some(s) = state.settings.try_get_untracked() {
                    web::replace_query(&s.to_query());
                }
            },
            std::time::Duration::from_millis(URL_QUIET_MS),
        );
    }

    /// Reads the workspace without subscribing to `revision`.
    pub fn with_ws_untracked<U>(&self, f: impl FnOnce(&Workspace) -> U) -> Option<U> {
        self.ws.with_value(|w| w.as_ref().map(f))
    }

    fn bump(&self) {
        self.revision.update(|r| *r += 1);
    }

    /// Reacts to a settings change: regenerate, or re-threshold, and keep the URL.
    pub fn apply(&self, s: &Settings) {
        self.write_url_soon();
        let key = s.gen_key();
        let same = self.ws.with_value(|w| w.as_ref().is_some_and(|w| w.key == key));
        let generating = self.progress.get_untracked().is_some();
        if !(same || generating && self.gen_key.get_value() == Some(key)) {
            self.generate(*s);
            return;
        }
        let rescore_ms = self
            .ws
            .try_update_value(|w| match w {
                Some(w) if (w.params, w.criterion, w.removal) != (s.params, s.criterion, s.removal) => {
                    let t0 = web::now_ms();
                    w.rescore(s.params, s.criterion, s.removal);
                    Some(web::now_ms() - t0)
                }
                _ => None,
            })
            .flatten();
        if let Some(rescore_ms) = rescore_ms {
            self.bump();
            let (state, at) = (*self, self.input_at.get_value());
            web::after_updates(move || {
                if let Some(t0) = at {
                    state.timings.update(|t| {
                        t.rethreshold_ms = Some(web::now_ms() - t0);
                        t.rescore_ms = Some(rescore_ms);
                    });
                }
            });
        }
        self.clamp_selection();
    }

    /// Starts a chunked generate-and-audit; a newer one cancels it.
    fn generate(&self, s: Settings) {
        let token = self.gen_token.get_value() + 1;
        self.gen_token.set_value(token);
        self.gen_key.set_value(Some(s.gen_key()));
        self.progress.set(Some(0.0));
        let state = *self;
        leptos::task::spawn_local(async move {
            let t0 = web::now_ms();
            let mut work_ms = 0.0;
            let mut g = match Generator::new(s.gen_key()) {
                Ok(g) => g,
                Err(e) => {
                    state.notices.update(|n| n.push(Notice(format!("settings refused: {e}"))));
                    state.progress.set(None);
                    return;
                }
            };
            loop {
                if state.gen_token.try_get_value() != Some(token) {
                    return;
                }
                let w0 = web::now_ms();
                let step = g.step(CHUNK_SCENES);
                work_ms += web::now_ms() - w0;
                match step {
                    Ok(true) => break,
                    Ok(false) => state.progress.set(Some(g.progress())),
                    Err(e) => {
                        state.notices.update(|n| n.push(Notice(format!("audit failed: {e}"))));
                        state.progress.set(None);
                        return;
                    }
                }
                web::next_macrotask().await;
            }
            let now = state.settings.get_untracked();
            let w0 = web::now_ms();
            let ws = g.finish(now.params, now.criterion, now.removal);
            work_ms += web::now_ms() - w0;
            let (scenes, agents) = ws.as_ref().map_or((0, 0), |w| (w.scene_count(), w.sets.iter().map(|s| s.audited.agent_count()).sum()));
            state.ws.set_value(ws);
            state.timings.update(|t| {
                t.generate_ms = Some(web::now_ms() - t0);
                t.audit_ms = Some(work_ms);
                t.generate_scenes = scenes;
                t.agents = agents;
            });
            state.progress.set(None);
            state.gen_key.set_value(None);
            state.clamp_selection();
            if state.auto_select.get_value() {
                state.auto_select.set_value(false);
                state.select_most_corrected();
            }
            state.generation.update(|g| *g += 1);
            state.bump();
            // Settings may have moved on while the last chunk ran.
            state.apply(&state.settings.get_untracked());
        });
    }

    /// Opens the scene with the largest TCM correction and its first flagged agent.
    fn select_most_corrected(&self) {
        let pick = self.ws.with_value(|w| {
            let w = w.as_ref()?;
            let row = crate::state::workspace::most_corrected(w)?;
            let agent = w.flags.get(row.flat).and_then(|f| f.iter().position(|&x| x));
            Some(crate::state::settings::Selection { scene: row.flat, agent })
        });
        if let Some(sel) = pick {
            self.settings.update(|s| s.selection = sel);
        }
    }

    /// A selection past the end of the set falls back to scene 0, with a notice.
    fn clamp_selection(&self) {
        let Some((count, agents)) = self.ws.with_value(|w| {
            w.as_ref().map(|w| {
                let sel = self.settings.get_untracked().selection;
                (w.scene_count(), w.scene(sel.scene).map(|(_, s, _)| s.perceived.len()))
            })
        }) else {
            return;
        };
        let sel = self.settings.get_untracked().selection;
        if sel.scene >= count {
            self.notices.update(|n| n.push(Notice(format!("scene={} is past the last scene ({}); showing scene 0", sel.scene, count - 1))));
            self.settings.update(|s| s.selection = crate::state::settings::Selection { scene: 0, agent: None });
        } else if let (Some(a), Some(n)) = (sel.agent, agents)
            && a >= n
        {
            self.notices.update(|v| v.push(Notice(format!("agent={a} is not in scene {} ({n} agents)", sel.scene))));
            self.settings.update(|s| s.selection.agent = None);
        }
    }
}
