//! The "Audit a planner" page's controller: every signal of the page, and
//! what the page does (list the models and runs, upload, follow a run's
//! stream, reconnect, fetch its report files, delete, resume). The pure
//! state of a run is [`crate::state::audit`]; the fetch code [`crate::api`].

use leptos::prelude::*;
use leptos::task::spawn_local;

use cadet_api::{ModelInfo, RunInfo, RunStatus};

use crate::api::{self, ApiError};
use crate::state::audit::{AuditForm, RunView, svg_title};
use crate::web;

/// Reconnects in a row without a new event before the page gives up.
const MAX_RECONNECTS: u32 = 8;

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
    /// The upload's bytes sent and in all, while it goes out.
    pub upload_sent: RwSignal<Option<(f64, f64)>>,
    /// Why the last start was refused.
    pub error: RwSignal<Option<String>>,
    pub history: RwSignal<Load<Vec<RunInfo>>>,
    /// Why the last delete / resume failed.
    pub history_note: RwSignal<Option<String>>,
    /// What the last delete did, for a screen reader (the row is gone).
    pub history_done: RwSignal<Option<String>>,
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
    pub(super) fn new() -> Self {
        Self {
            models: RwSignal::new(Load::Loading),
            model: RwSignal::new(String::new()),
            files: RwSignal::new_local(Vec::new()),
            file_note: RwSignal::new(None),
            form: RwSignal::new(AuditForm::default()),
            uploading: RwSignal::new(false),
            upload_sent: RwSignal::new(None),
            error: RwSignal::new(None),
            history: RwSignal::new(Load::Loading),
            history_note: RwSignal::new(None),
            history_done: RwSignal::new(None),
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

    /// Adds frame files (replacing any of the same name: a run names its
    /// frames by file name), sorted by name; the note names the files
    /// replaced and the `skipped` ones that are not frames.
    pub(super) fn add_files(self, picked: Vec<Picked>, skipped: &[String]) {
        let added = picked.len();
        let mut replaced = Vec::new();
        self.files.update(|files| {
            for p in picked {
                let before = files.len();
                files.retain(|f| f.name != p.name);
                if files.len() < before {
                    replaced.push(p.name.clone());
                }
                files.push(p);
            }
            files.sort_by(|a, b| a.name.cmp(&b.name));
        });
        self.error.set(None);
        let list =
            |names: &[String]| names.iter().take(5).cloned().collect::<Vec<_>>().join(", ") + if names.len() > 5 { ", …" } else { "" };
        let mut parts = Vec::new();
        if !replaced.is_empty() {
            parts.push(format!(
                "replaced {} already in the list by the file of the same name just added: {}",
                replaced.len(),
                list(&replaced)
            ));
        }
        if !skipped.is_empty() {
            parts.push(format!(
                "skipped {} that {} not .safetensors: {}",
                skipped.len(),
                if skipped.len() == 1 { "is" } else { "are" },
                list(skipped)
            ));
        }
        self.file_note.set((!parts.is_empty()).then(|| format!("added {added} frame file(s); {}", parts.join("; "))));
    }

    /// Uploads the files and opens the new run.
    pub(super) fn start(self) {
        let model = self.model.get_untracked();
        let files = self.files.get_untracked();
        let refuse = |why: String| self.error.set(Some(why));
        if model.is_empty() {
            return refuse(String::from("Choose a model first."));
        }
        if files.is_empty() {
            return refuse(String::from("Add at least one frame file (.safetensors)."));
        }
        let Ok(params) = self.form.get_untracked().params_json() else {
            // The reason is under the fields already, and they are marked:
            // the keyboard goes to the first, where it is read with it.
            web::after_updates(|| web::focus(".param-grid input[aria-invalid=true]"));
            return refuse(String::from("Not started: a parameter above is not valid."));
        };
        self.error.set(None);
        self.uploading.set(true);
        spawn_local(async move {
            let parts: Vec<(String, web_sys::File)> = files.iter().map(|p| (p.name.clone(), p.file.clone())).collect();
            self.upload_sent.set(None);
            let sent = self.upload_sent;
            let result = api::start(&model, &params, &parts, move |done, total| sent.set(Some((done, total)))).await;
            self.uploading.set(false);
            self.upload_sent.set(None);
            match result {
                Ok(started) => {
                    self.open(started.id);
                    self.load_history();
                }
                Err(e) => {
                    // No status: no server answered, so none refused.
                    let lead = if e.status == 0 { "The audit was not sent" } else { "The server refused the audit" };
                    self.error.set(Some(format!("{lead}: {}", self.words(&e))));
                }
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
        // The keyboard follows the run it asked for (a start, a history
        // entry, a resume), where the pressed button may have gone.
        web::after_updates(|| web::focus("#run-title"));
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
                    self.update_run(|r| r.learn(&detail.run));
                }
            });
        }
        spawn_local(self.follow(generation, id, signal));
    }

    pub(super) fn stop_stream(self) {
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
                Err(e) if e.status == 404 => {
                    // No such run (deleted, or a mistyped link): no run shell
                    // that says "queued" for it.
                    self.stop_stream();
                    self.run.set(None);
                    web::replace_query("page=audit");
                    self.error
                        .set(Some(format!("Run {id} was not found (deleted, or a link to another server's run): {}", self.words(&e))));
                    return;
                }
                Err(e) if e.unauthorized() => {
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
                self.update_run(|r| r.describe(&detail.run));
                run_is_final = detail.run.status.is_final();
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
                    match cadet_api::parse_event(line) {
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
        self.update_run(|r| r.describe(&detail.run));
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
                    self.history_done.set(Some(format!("Run {id} deleted.")));
                    // Its row, and the button that was pressed, are gone.
                    web::after_updates(|| web::focus("#history-title"));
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
                    // The history still says `interrupted`: the run is queued
                    // again, and opening it must not start from the old word.
                    self.history.update(|h| {
                        if let Load::Ready(runs) = h {
                            runs.iter_mut().filter(|r| r.id == id).for_each(|r| r.status = RunStatus::Queued);
                        }
                    });
                    self.open(id);
                }
                Err(e) => self.history_note.set(Some(format!("Could not resume run {id}: {}", self.words(&e)))),
            }
            self.load_history();
        });
    }

    /// Offers one of the run's text files (summary.md, audit.jsonl) as a download.
    pub(super) fn download(self, name: &'static str) {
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

pub(super) fn has_extension(name: &str, ext: &str) -> bool {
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
