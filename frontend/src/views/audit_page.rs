//! The "Audit a planner" page (`?page=audit`): a frozen planning head on
//! the server (`cadet serve --models DIR`) audited on the user's frame
//! files. Choose a model, add frames (files, a folder, or drag and drop),
//! set the parameters, start; the run streams in (both phases' progress,
//! a row per frame, the selected frame's bird's-eye view), then the
//! summary tables and the server's figures. Past runs reopen from the
//! history (streamed again from the start).
//!
//! Everything is computed on the server; this page only shows its
//! records (`cadet_core::record`). Fetch code lives in [`crate::api`], the
//! pure state in [`crate::audit`].

use leptos::prelude::*;
use leptos::task::spawn_local;
use wasm_bindgen::JsCast;

use crate::api::{self, ApiError, ModelInfo, RunInfo, RunStatus};
use crate::audit::{AuditForm, Removal, RunView, human_bytes, is_frame_file, shape_text, svg_title};
use crate::views::audit_bev::{AgentTable, Bev};
use crate::views::audit_history::History;
use crate::views::audit_summary::{Figures, SummaryTables};
use crate::views::nav::{Page, PageNav};
use crate::web;

/// Reconnects in a row without a new event before the page gives up.
const MAX_RECONNECTS: u32 = 8;
/// File names listed before "and N more".
const LISTED_FILES: usize = 10;

/// A frame file the user added.
#[derive(Debug, Clone)]
pub struct Picked {
    /// The file's name, with its folder when it came from one.
    pub name: String,
    pub bytes: f64,
    pub file: web_sys::File,
}

/// Something fetched: on its way, there, or why not.
#[derive(Debug, Clone, PartialEq)]
pub enum Load<T> {
    Loading,
    Ready(T),
    Failed(String),
}

/// A report figure, ready for an `<img>`.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    pub name: String,
    /// The figure's own title (its first text), for the alt text.
    pub title: String,
    pub data_url: String,
}

/// Every signal of the page; `Copy`, so views take it by value.
#[derive(Debug, Clone, Copy)]
pub struct AuditState {
    pub models: RwSignal<Load<Vec<ModelInfo>>>,
    pub model: RwSignal<String>,
    pub files: RwSignal<Vec<Picked>, LocalStorage>,
    /// What the last add skipped, in words.
    pub file_note: RwSignal<Option<String>>,
    pub form: RwSignal<AuditForm>,
    pub uploading: RwSignal<bool>,
    /// Why the last start was refused.
    pub error: RwSignal<Option<String>>,
    pub history: RwSignal<Load<Vec<RunInfo>>>,
    /// Why the last delete / resume failed.
    pub history_note: RwSignal<Option<String>>,
    pub run: RwSignal<Option<RunView>>,
    /// The stream's trouble (reconnecting, lost), in words.
    pub stream_note: RwSignal<Option<String>>,
    /// Index of the selected frame in the run's stream order.
    pub selected: RwSignal<Option<usize>>,
    pub selected_agent: RwSignal<Option<usize>>,
    pub reports: RwSignal<Vec<String>>,
    pub figures: RwSignal<Vec<Figure>>,
    /// The API answered 401: show the token field.
    pub needs_token: RwSignal<bool>,
    /// Bumped when another run is opened; an older stream sees it and stops.
    stream_generation: StoredValue<u64>,
    abort: StoredValue<Option<web_sys::AbortController>, LocalStorage>,
}

impl AuditState {
    fn new() -> Self {
        Self {
            models: RwSignal::new(Load::Loading),
            model: RwSignal::new(String::new()),
            files: RwSignal::new_local(Vec::new()),
            file_note: RwSignal::new(None),
            form: RwSignal::new(AuditForm::default()),
            uploading: RwSignal::new(false),
            error: RwSignal::new(None),
            history: RwSignal::new(Load::Loading),
            history_note: RwSignal::new(None),
            run: RwSignal::new(None),
            stream_note: RwSignal::new(None),
            selected: RwSignal::new(None),
            selected_agent: RwSignal::new(None),
            reports: RwSignal::new(Vec::new()),
            figures: RwSignal::new(Vec::new()),
            needs_token: RwSignal::new(api::token().is_some()),
            stream_generation: StoredValue::new(0),
            abort: StoredValue::new_local(None),
        }
    }

    /// An error in words, handled here once: a 401 also opens the token field.
    fn words(self, e: &ApiError) -> String {
        if e.unauthorized() {
            self.needs_token.set(true);
            format!("{e}. Enter the server's token above.")
        } else {
            e.to_string()
        }
    }

    pub fn load_models(self) {
        spawn_local(async move {
            match api::models().await {
                Ok(models) => {
                    let current = self.model.get_untracked();
                    if !models.iter().any(|m| m.name == current) {
                        self.model.set(models.first().map(|m| m.name.clone()).unwrap_or_default());
                    }
                    self.models.set(Load::Ready(models));
                }
                Err(e) => self.models.set(Load::Failed(self.words(&e))),
            }
        });
    }

    pub fn load_history(self) {
        spawn_local(async move {
            match api::runs().await {
                Ok(runs) => self.history.set(Load::Ready(runs)),
                Err(e) => self.history.set(Load::Failed(self.words(&e))),
            }
        });
    }

    /// Adds frame files (replacing any of the same name), sorted by name;
    /// `skipped` files that are not frames are named in the note.
    fn add_files(self, picked: Vec<Picked>, skipped: &[String]) {
        let added = picked.len();
        self.files.update(|files| {
            for p in picked {
                files.retain(|f| f.name != p.name);
                files.push(p);
            }
            files.sort_by(|a, b| a.name.cmp(&b.name));
        });
        self.error.set(None);
        self.file_note.set(match (added, skipped) {
            (_, []) => None,
            (n, s) => Some(format!(
                "added {n} frame file(s); skipped {} that {} not .safetensors: {}",
                s.len(),
                if s.len() == 1 { "is" } else { "are" },
                s.iter().take(5).cloned().collect::<Vec<_>>().join(", ") + if s.len() > 5 { ", …" } else { "" }
            )),
        });
    }

    /// Uploads the files and opens the new run.
    fn start(self) {
        let model = self.model.get_untracked();
        let files = self.files.get_untracked();
        let refuse = |why: String| self.error.set(Some(why));
        if model.is_empty() {
            return refuse(String::from("Choose a model first."));
        }
        if files.is_empty() {
            return refuse(String::from("Add at least one frame file (.safetensors)."));
        }
        let params = match self.form.get_untracked().params_json() {
            Ok(p) => p,
            Err(e) => return refuse(format!("The parameters are not valid: {e}.")),
        };
        self.error.set(None);
        self.uploading.set(true);
        spawn_local(async move {
            let parts: Vec<(String, web_sys::File)> = files.iter().map(|p| (p.name.clone(), p.file.clone())).collect();
            let result = api::start(&model, &params, &parts).await;
            self.uploading.set(false);
            match result {
                Ok(started) => {
                    self.open(started.id);
                    self.load_history();
                }
                Err(e) => self.error.set(Some(format!("The server refused the audit: {}", self.words(&e)))),
            }
        });
    }

    /// Shows run `id`, streaming its events from the start; any stream of
    /// the previously shown run is aborted.
    pub fn open(self, id: String) {
        let generation = self.stream_generation.get_value() + 1;
        self.stream_generation.set_value(generation);
        self.stop_stream();
        let known = self.history.with_untracked(|h| match h {
            Load::Ready(runs) => runs.iter().find(|r| r.id == id).cloned(),
            _ => None,
        });
        self.run.set(Some(known.as_ref().map_or_else(|| RunView::new(&id), RunView::from_info)));
        self.selected.set(None);
        self.selected_agent.set(None);
        self.reports.set(Vec::new());
        self.figures.set(Vec::new());
        self.stream_note.set(None);
        web::replace_query(&format!("page=audit&run={}", js_sys::encode_uri_component(&id)));
        let Ok(controller) = web_sys::AbortController::new() else {
            self.stream_note.set(Some(String::from("This browser cannot stream the run's events (no AbortController).")));
            return;
        };
        let signal = controller.signal();
        self.abort.set_value(Some(controller));
        if known.is_none() {
            // A run not in the history yet (just started): what it is comes
            // from its description, while its events stream in.
            let id = id.clone();
            spawn_local(async move {
                if let Ok(detail) = api::run(&id).await
                    && self.is_current(generation)
                {
                    self.update_run(|r| r.learn(&detail.info));
                }
            });
        }
        spawn_local(self.follow(generation, id, signal));
    }

    fn stop_stream(self) {
        self.abort.update_value(|a| {
            if let Some(a) = a.take() {
                a.abort();
            }
        });
    }

    fn is_current(self, generation: u64) -> bool {
        self.stream_generation.get_value() == generation
    }

    /// Changes the open run, if one is open.
    fn update_run(self, change: impl FnOnce(&mut RunView)) {
        self.run.update(|r| {
            if let Some(r) = r {
                change(r);
            }
        });
    }

    /// Reads the run's stream until it has said all it will, reconnecting
    /// after the last event seen when the connection drops mid-run.
    async fn follow(self, generation: u64, id: String, signal: web_sys::AbortSignal) {
        let mut quiet_reconnects = 0_u32;
        let mut last_trouble = String::new();
        loop {
            let after = self.run.with_untracked(|r| r.as_ref().map_or(0, |r| r.last_id));
            let outcome = self.read_stream(generation, &id, after, &signal).await;
            if !self.is_current(generation) {
                return;
            }
            // The connection closed cleanly and brought nothing new.
            let said_all = matches!(outcome, Ok(false));
            match outcome {
                Ok(true) => quiet_reconnects = 0,
                Ok(false) => quiet_reconnects += 1,
                Err(e) if e.aborted() => return,
                Err(e) if e.unauthorized() || e.status == 404 => {
                    self.stream_note.set(Some(format!("Cannot stream this run: {}", self.words(&e))));
                    return;
                }
                Err(e) => {
                    quiet_reconnects += 1;
                    last_trouble = e.to_string();
                }
            }
            if self.run.with_untracked(|r| r.as_ref().is_some_and(|r| r.ended)) {
                break;
            }
            // The stream closed before its last word: the run may have ended
            // without one (its state says), or the connection dropped.
            let mut run_is_final = false;
            if let Ok(detail) = api::run(&id).await {
                if !self.is_current(generation) {
                    return;
                }
                self.update_run(|r| r.describe(&detail.info));
                run_is_final = detail.info.status.is_final();
                // A final run's events are all stored: once a clean replay
                // brings nothing new, that was everything. After a dropped
                // connection the rest is still to be read.
                if run_is_final && said_all {
                    break;
                }
            }
            if quiet_reconnects > MAX_RECONNECTS {
                let why = if last_trouble.is_empty() { String::from("the server kept closing it") } else { last_trouble };
                self.stream_note.set(Some(format!("Lost the event stream of this run ({why}). Reopen it from the history to try again.")));
                return;
            }
            if quiet_reconnects > 0 {
                self.stream_note.set(Some(format!("The event stream was interrupted; reconnecting (attempt {quiet_reconnects})…")));
            }
            // A final run's rest is stored: read it at once; a live one may need time.
            if !run_is_final {
                sleep_ms(250 * 2_i32.pow(quiet_reconnects.min(4))).await;
            }
            if !self.is_current(generation) {
                return;
            }
        }
        self.stream_note.set(None);
        self.finish(generation, &id).await;
    }

    /// One connection: applies its events as they come. `Ok(true)` when it
    /// delivered any.
    async fn read_stream(self, generation: u64, id: &str, after: u64, signal: &web_sys::AbortSignal) -> Result<bool, ApiError> {
        let mut stream = api::EventStream::open(id, after, signal).await?;
        let mut any = false;
        while let Some(lines) = stream.next_lines().await? {
            if !self.is_current(generation) {
                return Ok(any);
            }
            if lines.is_empty() {
                continue;
            }
            any = true;
            // One update per chunk: a burst of events redraws once.
            self.update_run(|r| {
                for line in &lines {
                    match api::parse_event(line) {
                        Ok(event) => r.apply(event),
                        Err(e) => r.unreadable.push(e),
                    }
                }
            });
            if self.selected.get_untracked().is_none() && self.run.with_untracked(|r| r.as_ref().is_some_and(|r| !r.frames.is_empty())) {
                self.selected.set(Some(0));
            }
        }
        Ok(any)
    }

    /// After the stream: the run's final state, its report files and figures.
    async fn finish(self, generation: u64, id: &str) {
        self.load_history();
        let detail = match api::run(id).await {
            Ok(d) => d,
            Err(e) => {
                if self.is_current(generation) {
                    self.stream_note.set(Some(format!("Could not read the run's report files: {}", self.words(&e))));
                }
                return;
            }
        };
        if !self.is_current(generation) {
            return;
        }
        self.update_run(|r| r.describe(&detail.info));
        self.reports.set(detail.reports.clone());
        // Fetched (not linked), so the bearer token goes with each request.
        for name in detail.reports.iter().filter(|n| has_extension(n, "svg")) {
            let svg = match api::run_file(id, name).await {
                Ok(svg) => svg,
                Err(e) => {
                    if self.is_current(generation) {
                        self.stream_note.set(Some(format!("Could not load the figure {name}: {}", self.words(&e))));
                    }
                    continue;
                }
            };
            if !self.is_current(generation) {
                return;
            }
            let data_url = format!("data:image/svg+xml;charset=utf-8,{}", js_sys::encode_uri_component(&svg));
            let title = svg_title(&svg).unwrap_or_else(|| name.clone());
            self.figures.update(|f| f.push(Figure { name: name.clone(), title, data_url }));
        }
    }

    pub fn delete(self, id: String) {
        let confirmed = web_sys::window()
            .and_then(|w| w.confirm_with_message(&format!("Delete run {id}, its uploads and its reports?")).ok())
            .unwrap_or(false);
        if !confirmed {
            return;
        }
        spawn_local(async move {
            match api::delete(&id).await {
                Ok(()) => {
                    self.history_note.set(None);
                    if self.run.with_untracked(|r| r.as_ref().is_some_and(|r| r.id == id)) {
                        self.stream_generation.update_value(|g| *g += 1);
                        self.stop_stream();
                        self.run.set(None);
                        web::replace_query("page=audit");
                    }
                }
                Err(e) => self.history_note.set(Some(format!("Could not delete run {id}: {}", self.words(&e)))),
            }
            self.load_history();
        });
    }

    pub fn resume(self, id: String) {
        spawn_local(async move {
            match api::resume(&id).await {
                Ok(()) => {
                    self.history_note.set(None);
                    self.open(id);
                }
                Err(e) => self.history_note.set(Some(format!("Could not resume run {id}: {}", self.words(&e)))),
            }
            self.load_history();
        });
    }

    /// Offers one of the run's text files (summary.md, audit.jsonl) as a download.
    fn download(self, name: &'static str) {
        let Some(id) = self.run.with_untracked(|r| r.as_ref().map(|r| r.id.clone())) else { return };
        spawn_local(async move {
            match api::run_file(&id, name).await {
                Ok(text) => {
                    let mime = if has_extension(name, "md") { "text/markdown" } else { "application/x-ndjson" };
                    web::download_text(&format!("cadet-audit-{id}-{name}"), mime, &text);
                }
                Err(e) => self.stream_note.set(Some(format!("Could not download {name}: {}", self.words(&e)))),
            }
        });
    }
}

fn has_extension(name: &str, ext: &str) -> bool {
    std::path::Path::new(name).extension().is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

async fn sleep_ms(ms: i32) {
    let promise = js_sys::Promise::new(&mut |resolve, _| {
        if let Some(w) = web_sys::window() {
            let _ = w.set_timeout_with_callback_and_timeout_and_arguments_0(&resolve, ms);
        }
    });
    let _ = wasm_bindgen_futures::JsFuture::from(promise).await;
}

// ---------------------------------------------------------------- adding files

fn picked(name: String, file: web_sys::File) -> Picked {
    Picked { name, bytes: file.size(), file }
}

/// The files of an `<input type=file>` (with their folder path when the
/// input picks a folder), split into frames and the names of the rest.
fn from_input(input: &web_sys::HtmlInputElement) -> (Vec<Picked>, Vec<String>) {
    let (mut frames, mut skipped) = (Vec::new(), Vec::new());
    let Some(list) = input.files() else { return (frames, skipped) };
    for k in 0..list.length() {
        let Some(file) = list.get(k) else { continue };
        let relative = js_sys::Reflect::get(&file, &"webkitRelativePath".into()).ok().and_then(|v| v.as_string()).unwrap_or_default();
        let name = if relative.is_empty() { file.name() } else { relative };
        if is_frame_file(&name) { frames.push(picked(name, file)) } else { skipped.push(name) }
    }
    (frames, skipped)
}

async fn entry_file(entry: &web_sys::FileSystemFileEntry) -> Result<web_sys::File, wasm_bindgen::JsValue> {
    let promise = js_sys::Promise::new(&mut |resolve, reject| entry.file_with_callback_and_callback(&resolve, &reject));
    wasm_bindgen_futures::JsFuture::from(promise).await?.dyn_into()
}

async fn directory_batch(reader: &web_sys::FileSystemDirectoryReader) -> Result<Vec<web_sys::FileSystemEntry>, wasm_bindgen::JsValue> {
    let mut failed = None;
    let promise = js_sys::Promise::new(&mut |resolve, reject| {
        if let Err(e) = reader.read_entries_with_callback_and_callback(&resolve, &reject) {
            failed = Some(e);
        }
    });
    if let Some(e) = failed {
        return Err(e);
    }
    let batch: js_sys::Array = wasm_bindgen_futures::JsFuture::from(promise).await?.dyn_into()?;
    Ok(batch.iter().map(JsCast::unchecked_into).collect())
}

/// Every file under dropped entries (folders walked to the bottom),
/// split into frames and the names of the rest.
async fn from_entries(roots: Vec<web_sys::FileSystemEntry>) -> Result<(Vec<Picked>, Vec<String>), wasm_bindgen::JsValue> {
    let (mut frames, mut skipped) = (Vec::new(), Vec::new());
    let mut todo = roots;
    while let Some(entry) = todo.pop() {
        let path = entry.full_path().trim_start_matches('/').to_string();
        if entry.is_directory() {
            let reader = entry.unchecked_into::<web_sys::FileSystemDirectoryEntry>().create_reader();
            // readEntries hands out a folder in batches until an empty one.
            loop {
                let batch = directory_batch(&reader).await?;
                if batch.is_empty() {
                    break;
                }
                todo.extend(batch);
            }
        } else if !is_frame_file(&path) {
            skipped.push(path);
        } else {
            let file = entry_file(entry.unchecked_ref()).await?;
            frames.push(picked(path, file));
        }
    }
    Ok((frames, skipped))
}

fn on_drop(state: &AuditState, ev: &web_sys::DragEvent) {
    let state = *state;
    let Some(transfer) = ev.data_transfer() else { return };
    // The items are readable only during the event: take the entries now, walk them after.
    let items = transfer.items();
    let (mut entries, mut loose) = (Vec::new(), Vec::new());
    for k in 0..items.length() {
        let Some(item) = items.get(k) else { continue };
        if item.kind() != "file" {
            continue;
        }
        match item.webkit_get_as_entry() {
            Ok(Some(entry)) => entries.push(entry),
            _ => {
                if let Ok(Some(file)) = item.get_as_file() {
                    loose.push(file);
                }
            }
        }
    }
    spawn_local(async move {
        match from_entries(entries).await {
            Ok((mut frames, mut skipped)) => {
                for file in loose {
                    let name = file.name();
                    if is_frame_file(&name) { frames.push(picked(name, file)) } else { skipped.push(name) }
                }
                state.add_files(frames, &skipped);
            }
            Err(e) => {
                let why = e.dyn_ref::<js_sys::Error>().map_or_else(|| String::from("the browser refused"), |e| String::from(e.message()));
                state.file_note.set(Some(format!("Could not read the dropped files: {why}")));
            }
        }
    });
}

// ---------------------------------------------------------------- components

/// The page: header with the page switch, the new-audit form and the
/// history on the left, the open run on the right.
#[component]
pub fn AuditPage() -> impl IntoView {
    let state = AuditState::new();
    state.load_models();
    state.load_history();
    if let Some(id) = run_in_query(&web::query()) {
        state.open(id);
    }
    on_cleanup(move || state.stop_stream());
    view! {
        <div class="app audit-page">
            <header class="top">
                <div>
                    <h1>"CADET workbench"</h1>
                    <p class="sub">"Audit a frozen planning head on your own frames: influence by ablation, the physics prior, PCR flags and test-time masking, computed by the server."</p>
                </div>
                <PageNav current=Page::Audit />
            </header>
            <TokenBar state />
            <div class="layout audit-layout">
                <aside class="side">
                    <NewAudit state />
                    <History state />
                </aside>
                <main class="main">
                    <RunPanel state />
                    <Show when=move || state.run.with(Option::is_some)>
                        <div class="row">
                            <FrameTable state />
                            <Bev state />
                        </div>
                        <AgentTable state />
                        <SummaryTables state />
                        <Figures state />
                    </Show>
                </main>
            </div>
        </div>
    }
}

/// `run=<id>` of the page's query.
fn run_in_query(query: &str) -> Option<String> {
    let params = web_sys::UrlSearchParams::new_with_str(query).ok()?;
    params.get("run").filter(|id| !id.is_empty())
}

/// The bearer-token field: shown once the API has answered 401 (or a
/// token is kept for this tab).
#[component]
fn TokenBar(state: AuditState) -> impl IntoView {
    let draft = RwSignal::new(String::new());
    let has_token = RwSignal::new(api::token().is_some());
    let apply = move |token: Option<String>| {
        api::set_token(token.as_deref());
        has_token.set(api::token().is_some());
        draft.set(String::new());
        state.needs_token.set(has_token.get_untracked());
        state.load_models();
        state.load_history();
        if let Some(id) = state.run.with_untracked(|r| r.as_ref().map(|r| r.id.clone())) {
            state.open(id);
        }
    };
    view! {
        <Show when=move || state.needs_token.get()>
            <form class="token-bar" id="token-bar" aria-label="Server token"
                on:submit=move |ev| {
                    ev.prevent_default();
                    apply(Some(draft.get_untracked()));
                }>
                <label for="api-token">
                    {move || if has_token.get() { "The server's token (kept for this tab; enter another to replace it)" } else { "This server needs a token (cadet serve --token)" }}
                </label>
                <input id="api-token" type="password" autocomplete="off" prop:value=move || draft.get()
                    on:input=move |ev| draft.set(event_target_value(&ev)) />
                <button type="submit" id="api-token-use">"Use token"</button>
                <Show when=move || has_token.get()>
                    <button type="button" on:click=move |_| apply(None)>"Forget token"</button>
                </Show>
            </form>
        </Show>
    }
}

/// A number field of the parameters; a value that does not parse is named.
#[component]
fn ParamField(
    state: AuditState,
    id: &'static str,
    label: &'static str,
    hint: &'static str,
    min: f64,
    max: Option<f64>,
    step: f64,
    get: fn(&AuditForm) -> f64,
    set: fn(&mut AuditForm, f64),
) -> impl IntoView {
    let value = Memo::new(move |_| get(&state.form.get()));
    view! {
        <div class="field">
            <label for=id>{label}</label>
            <input id=id type="number" min=min max=max step=step aria-describedby=format!("{id}-hint")
                prop:value=move || value.get().to_string()
                on:change=move |ev| {
                    let raw = event_target_value(&ev);
                    match raw.trim().parse::<f64>() {
                        Ok(v) if v.is_finite() => state.form.update(|f| set(f, v)),
                        _ => {
                            state.error.set(Some(format!("{label}: {raw:?} is not a number; kept {}", value.get_untracked())));
                            event_target::<web_sys::HtmlInputElement>(&ev).set_value(&value.get_untracked().to_string());
                        }
                    }
                } />
            <small class="hint" id=format!("{id}-hint")>{hint}</small>
        </div>
    }
}

/// The selected model in words: plan format and inputs.
fn model_text(m: &ModelInfo) -> String {
    let inputs: Vec<String> = m.inputs.iter().map(|p| format!("{} {}", p.name, shape_text(&p.shape))).collect();
    let plan = match m.plan_format.as_str() {
        "modes" => "plan modes + scores (best mode of the frame's command)",
        "plan" => "cumulative waypoints",
        other => other,
    };
    let agents = m.agents.map_or_else(|| String::from("any number of agents"), |n| format!("{n} agents"));
    format!(
        "{plan}{} · {agents} · {} · inputs: {}",
        if m.plan_is_delta { ", per-step deltas" } else { "" },
        human_bytes(m.bytes as f64),
        inputs.join(", ")
    )
}

#[component]
fn NewAudit(state: AuditState) -> impl IntoView {
    let dragging = RwSignal::new(false);
    // `webkitdirectory` (pick a folder) is not an attribute the view macro knows.
    let folder = NodeRef::<leptos::html::Input>::new();
    Effect::new(move |_| {
        if let Some(input) = folder.get() {
            let _ = input.set_attribute("webkitdirectory", "");
        }
    });
    let on_input = move |ev: web_sys::Event| {
        let input = event_target::<web_sys::HtmlInputElement>(&ev);
        let (frames, skipped) = from_input(&input);
        state.add_files(frames, &skipped);
        // Cleared, so picking the same file again is a change.
        input.set_value("");
    };
    let model_select = move || {
        match state.models.get() {
        Load::Loading => view! { <p class="sub" id="models-status">"loading the server's models…"</p> }.into_any(),
        Load::Failed(e) => view! {
            <p class="error" id="models-status" role="alert">{format!("Could not list the models: {e}")}</p>
            <button type="button" on:click=move |_| state.load_models()>"Try again"</button>
        }
        .into_any(),
        Load::Ready(models) if models.is_empty() => view! {
            <p class="error" id="models-status" role="alert">"This server offers no models: start it with cadet serve --models DIR (a folder of .onnx planning heads)."</p>
        }
        .into_any(),
        Load::Ready(models) => {
            let detail = models.clone();
            view! {
                <div class="field">
                    <label for="audit-model">"planning head"</label>
                    <select id="audit-model" aria-describedby="audit-model-detail" prop:value=move || state.model.get()
                        on:change=move |ev| state.model.set(event_target_value(&ev))>
                        {models.into_iter().map(|m| {
                            let name = m.name.clone();
                            view! { <option value=name.clone() selected=move || state.model.get() == name>{m.name}</option> }
                        }).collect_view()}
                    </select>
                    <small class="hint" id="audit-model-detail">
                        {move || detail.iter().find(|m| m.name == state.model.get()).map(model_text)}
                    </small>
                </div>
            }
            .into_any()
        }
    }
    };
    let file_summary = move || {
        state.files.with(|f| {
            if f.is_empty() {
                String::from("no frame files yet")
            } else {
                format!("{} frame file(s), {}", f.len(), human_bytes(f.iter().map(|p| p.bytes).sum()))
            }
        })
    };
    let listed = move || {
        state.files.with(|f| {
            let mut names: Vec<String> = f.iter().take(LISTED_FILES).map(|p| format!("{} ({})", p.name, human_bytes(p.bytes))).collect();
            if f.len() > LISTED_FILES {
                names.push(format!("… and {} more", f.len() - LISTED_FILES));
            }
            names
        })
    };
    view! {
        <form class="controls new-audit" aria-labelledby="new-audit-title" on:submit=move |ev| { ev.prevent_default(); state.start(); }>
            <h2 id="new-audit-title">"New audit"</h2>
            <fieldset>
                <legend>"Model"</legend>
                {model_select}
            </fieldset>
            <fieldset>
                <legend>"Frames"</legend>
                <div class="dropzone" id="dropzone" class:over=move || dragging.get()
                    on:dragover=move |ev: web_sys::DragEvent| {
                        ev.prevent_default();
                        if let Some(t) = ev.data_transfer() { t.set_drop_effect("copy"); }
                        dragging.set(true);
                    }
                    on:dragleave=move |_| dragging.set(false)
                    on:drop=move |ev: web_sys::DragEvent| {
                        ev.prevent_default();
                        dragging.set(false);
                        on_drop(&state, &ev);
                    }>
                    <p class="drop-hint">"Drop .safetensors frame files or a folder here, or choose them:"</p>
                    <div class="field">
                        <label for="frame-files">"frame files"</label>
                        <input id="frame-files" type="file" multiple accept=".safetensors" on:change=on_input />
                    </div>
                    <div class="field">
                        <label for="frame-folder">"a folder of frames"</label>
                        <input id="frame-folder" type="file" multiple node_ref=folder on:change=on_input />
                    </div>
                </div>
                <div class="files" aria-live="polite">
                    <p class="file-summary" id="file-summary">
                        <span>{file_summary}</span>
                        <Show when=move || state.files.with(|f| !f.is_empty())>
                            <button type="button" class="small" id="clear-files"
                                on:click=move |_| { state.files.set(Vec::new()); state.file_note.set(None); }>"clear"</button>
                        </Show>
                    </p>
                    <ul class="file-list" id="file-list">{move || listed().into_iter().map(|n| view! { <li>{n}</li> }).collect_view()}</ul>
                    <p class="note" id="file-note">{move || state.file_note.get()}</p>
                </div>
            </fieldset>
            <fieldset>
                <legend>"PCR and TCM"</legend>
                <div class="param-grid">
                    <ParamField state id="audit-theta" label="θ flag threshold" hint="flag when PCR > θ" min=0.0 max=Some(1.0) step=0.01
                        get=|f| f.theta set=|f, v| f.theta = v />
                    <ParamField state id="audit-lambda" label="λ stability weight" hint="PCR = I (1 − ρ)(1 + λσ)" min=0.0 max=None step=0.05
                        get=|f| f.lambda set=|f, v| f.lambda = v />
                    <ParamField state id="audit-rho-lo" label="ρ_lo implausible" hint="ρ < ρ_lo: CSI-ρ deletes them" min=0.0 max=Some(1.0) step=0.01
                        get=|f| f.rho_lo set=|f, v| f.rho_lo = v />
                    <ParamField state id="audit-rho-hi" label="ρ_hi protected" hint="ρ ≥ ρ_hi: never flagged" min=0.0 max=Some(1.0) step=0.01
                        get=|f| f.rho_hi set=|f, v| f.rho_hi = v />
                </div>
                <div class="field">
                    <label for="audit-removal">"removal operator"</label>
                    <select id="audit-removal" prop:value=move || state.form.get().removal.name()
                        on:change=move |ev| {
                            if let Some(r) = Removal::from_name(&event_target_value(&ev)) {
                                state.form.update(|f| f.removal = r);
                            }
                        }>
                        {Removal::ALL.into_iter().map(|r| view! {
                            <option value=r.name() selected=move || state.form.get().removal == r>{r.label()}</option>
                        }).collect_view()}
                    </select>
                </div>
                <div class="check">
                    <input id="audit-internal" type="checkbox" prop:checked=move || state.form.get().internal
                        on:change=move |ev| state.form.update(|f| f.internal = event_target_checked(&ev)) />
                    <label for="audit-internal">"internal-effect diagnostic (one more call where PCR flags)"</label>
                </div>
                <p class="note invalid" aria-live="polite">{move || state.form.get().params_json().err().map(|e| format!("Not valid: {e}"))}</p>
            </fieldset>
            <button type="submit" class="primary" id="start-audit" disabled=move || state.uploading.get()>
                {move || if state.uploading.get() { "uploading…" } else { "Start audit" }}
            </button>
            <p class="error" id="audit-error" role="alert">{move || state.error.get()}</p>
        </form>
    }
}

/// One phase's bar.
fn phase_bar(id: &'static str, step: &'static str, name: &'static str, progress: Option<(usize, usize)>) -> impl IntoView {
    let (value, max, words) = match progress {
        Some((done, total)) => (done as f64, total.max(1) as f64, format!("{done} / {total} frames")),
        None => (0.0, 1.0, String::from("waiting")),
    };
    view! {
        <div class="phase">
            <label for=id><span class="step">{step}</span>{name}</label>
            <progress id=id max=max value=value></progress>
            <span class="count">{words}</span>
        </div>
    }
}

fn params_text(run: &RunView) -> String {
    let files = run.files.map(|n| format!(" · {n} frame file(s)")).unwrap_or_default();
    let params = run
        .params
        .as_ref()
        .map(|p| {
            format!(
                " · θ {:.2} · ρ_lo {:.2} · ρ_hi {:.2} · λ {:.2} · removal {} · internal effect {}",
                p.theta,
                p.rho_lo,
                p.rho_hi,
                p.lambda,
                p.removal,
                if p.internal { "on" } else { "off" }
            )
        })
        .unwrap_or_default();
    format!("{}{files}{params}", if run.model.is_empty() { "model not known yet" } else { &run.model })
}

/// The open run: what it is, its state, both phases, its errors.
#[component]
fn RunPanel(state: AuditState) -> impl IntoView {
    let header = Memo::new(move |_| {
        state.run.with(|r| r.as_ref().map(|r| (r.id.clone(), r.status, params_text(r), r.ablation, r.masking, r.frames.len())))
    });
    let errors = Memo::new(move |_| state.run.with(|r| r.as_ref().map(|r| (r.errors.clone(), r.unreadable.clone())).unwrap_or_default()));
    let has = move |name: &'static str| state.reports.with(|r| r.iter().any(|n| n == name));
    move || match header.get() {
        None => view! {
            <section class="panel run intro" id="run">
                <h2>"No run open"</h2>
                <p>"Choose a planning head, add frame files and start an audit, or open a past run from the history. "
                   "Each frame is audited with batched forward passes only: every agent ablated once (influence), the physics prior ρ, "
                   "stability σ across environments, PCR flags, then test-time masking of the flagged agents."</p>
            </section>
        }
        .into_any(),
        Some((id, status, params, ablation, masking, n_frames)) => {
            let resume_id = id.clone();
            view! {
                <section class="panel run" id="run" aria-labelledby="run-title">
                    <header>
                        <h2 id="run-title">"Run "<code>{id.clone()}</code></h2>
                        <span class="badge" id="run-status" data-status=status.name()>{status.name()}</span>
                        <div class="exports" role="group" aria-label="Run actions">
                            <Show when=move || status == RunStatus::Interrupted>
                                {let id = resume_id.clone(); view! {
                                    <button type="button" id="run-resume" on:click=move |_| state.resume(id.clone())>"Resume"</button>
                                }}
                            </Show>
                            <Show when=move || has("summary.md")>
                                <button type="button" id="download-summary" on:click=move |_| state.download("summary.md")
                                    aria-label="Download the run's summary.md">"summary.md"</button>
                            </Show>
                            <Show when=move || { n_frames > 0 }>
                                <button type="button" id="download-jsonl" on:click=move |_| state.download("audit.jsonl")
                                    aria-label="Download the run's frame records (audit.jsonl)">"audit.jsonl"</button>
                            </Show>
                        </div>
                        <p class="sub">{params}</p>
                    </header>
                    <div class="phases" aria-live="polite">
                        {phase_bar("progress-ablation", "1", "ablation: influence, ρ, σ", ablation)}
                        {phase_bar("progress-masking", "2", "masking: TCM plans and probes", masking)}
                    </div>
                    <p class="note" id="stream-note" aria-live="polite">{move || state.stream_note.get()}</p>
                    {move || {
                        let (errors, unreadable) = errors.get();
                        (!errors.is_empty() || !unreadable.is_empty()).then(|| view! {
                            <ul class="run-errors" id="run-errors" role="alert">
                                {errors.into_iter().map(|e| {
                                    let what = match (e.fatal, e.frame) {
                                        (_, Some(k)) => format!("frame file {} was not audited: ", k + 1),
                                        (true, None) if e.code == "interrupted" => String::from("Interrupted: "),
                                        (true, None) => String::from("The run stopped: "),
                                        (false, None) => String::new(),
                                    };
                                    view! { <li class:fatal=e.fatal data-code=e.code>{what}{e.message}</li> }
                                }).collect_view()}
                                {unreadable.into_iter().map(|u| view! { <li>{format!("The page skipped {u}.")}</li> }).collect_view()}
                            </ul>
                        })
                    }}
                </section>
            }
            .into_any()
        }
    }
}

/// The live per-frame table; a row selects its frame.
#[component]
fn FrameTable(state: AuditState) -> impl IntoView {
    // Keyed by run and position: reopening another run rebuilds the rows.
    let rows = Memo::new(move |_| {
        state.run.with(|r| r.as_ref().map(|r| r.rows.iter().map(|row| (r.id.clone(), row.clone())).collect::<Vec<_>>()).unwrap_or_default())
    });
    let expected = Memo::new(move |_| state.run.with(|r| r.as_ref().and_then(|r| r.files)));
    let select = move |k: usize| {
        state.selected.set(Some(k));
        state.selected_agent.set(None);
    };
    view! {
        <section class="panel frames" aria-labelledby="frames-title">
            <header>
                <h2 id="frames-title">"Frames"</h2>
                <p class="sub">{move || {
                    let n = rows.with(Vec::len);
                    match expected.get() {
                        Some(total) => format!("{n} of {total} audited · plan correction: distance between the final waypoints of the base and the PCR-TCM plan"),
                        None => format!("{n} audited"),
                    }
                }}</p>
            </header>
            <div class="scroll">
                <table id="frame-table">
                    <thead>
                        <tr>
                            <th class="n">"#"</th><th>"frame"</th><th>"environment"</th><th class="n">"agents"</th>
                            <th class="n" title="flagged by PCR (masked by PCR-TCM)">"PCR flags"</th>
                            <th class="n" title="flagged by influence alone (occlusion baseline)">"influence-only"</th>
                            <th class="n" title="ρ ≥ ρ_hi: never flagged">"protected"</th>
                            <th class="n" title="distance between the final waypoints of the base and the PCR-TCM plan">"correction (m)"</th>
                        </tr>
                    </thead>
                    <tbody>
                        <For each=move || rows.get() key=|(id, r)| (id.clone(), r.index) let:pair>
                            {
                                let r = pair.1;
                                let k = r.index;
                                view! {
                                    <tr class:selected=move || state.selected.get() == Some(k) data-index=k.to_string()
                                        on:click=move |_| select(k)>
                                        <td class="n">{k + 1}</td>
                                        <td>
                                            <button type="button" class="link" aria-pressed=move || (state.selected.get() == Some(k)).to_string()
                                                on:click=move |ev| { ev.stop_propagation(); select(k); }>
                                                {r.frame_id.clone()}
                                            </button>
                                        </td>
                                        <td>{r.environment.clone()}</td>
                                        <td class="n">{r.agents}</td>
                                        <td class="n" class:flag={r.pcr_flags > 0}>{r.pcr_flags}</td>
                                        <td class="n">{r.influence_flags}</td>
                                        <td class="n" class:protect={r.protected > 0}>{r.protected}</td>
                                        <td class="n" data-value=r.correction_m.to_string()>{format!("{:.2}", r.correction_m)}</td>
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
