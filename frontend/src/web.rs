//! Small browser helpers: the clock (for the timing footer only), yielding
//! to the event loop between chunks, moving the focus, the URL query, and
//! downloads.

use wasm_bindgen::JsCast;
use wasm_bindgen::prelude::*;

/// Milliseconds from `performance.now()` (0 where there is no window).
pub fn now_ms() -> f64 {
    web_sys::window().and_then(|w| w.performance()).map_or(0.0, |p| p.now())
}

/// Resolves on the next macrotask (`setTimeout(0)`): the browser gets to
/// handle input and paint between chunks of work.
pub async fn next_macrotask() {
    let promise = js_sys::Promise::new(&mut |resolve, _reject| {
        if let Some(w) = web_sys::window() {
            let _ = w.set_timeout_with_callback_and_timeout_and_arguments_0(&resolve, 0);
        }
    });
    let _ = wasm_bindgen_futures::JsFuture::from(promise).await;
}

/// Microtask turns to wait before a reactive update counts as done: Leptos
/// runs effects as microtasks, a few levels deep at most.
const DRAIN_TURNS: usize = 100;

/// Runs `f` once the pending reactive updates (microtasks) have run, before
/// the browser's next task or frame: the page is then up to date, though
/// not yet painted.
pub fn after_updates(f: impl FnOnce() + 'static) {
    wasm_bindgen_futures::spawn_local(async move {
        for _ in 0..DRAIN_TURNS {
            let _ = wasm_bindgen_futures::JsFuture::from(js_sys::Promise::resolve(&JsValue::NULL)).await;
        }
        f();
    });
}

/// Moves the keyboard focus to the first element `selector` matches, if
/// any (scrolling it into view, as focus does).
pub fn focus(selector: &str) {
    let Some(doc) = web_sys::window().and_then(|w| w.document()) else { return };
    if let Some(el) = doc.query_selector(selector).ok().flatten().and_then(|e| e.dyn_into::<web_sys::HtmlElement>().ok()) {
        let _ = el.focus();
    }
}

/// After a pager's Previous / Next moved to place `at` of `len`: at an end
/// the pressed button is disabled and would drop the keyboard focus onto the
/// page, so it goes to the other button.
pub fn refocus_pager_at_end(at: usize, len: usize, previous: &'static str, next: &'static str) {
    if len > 1 && (at == 0 || at + 1 == len) {
        after_updates(move || focus(if at == 0 { next } else { previous }));
    }
}

/// The document's title (the tab, the window list, a screen reader's first words).
pub fn set_title(title: &str) {
    if let Some(doc) = web_sys::window().and_then(|w| w.document()) {
        doc.set_title(title);
    }
}

/// The page's query string (with the leading `?`, or empty).
pub fn query() -> String {
    web_sys::window().and_then(|w| w.location().search().ok()).unwrap_or_default()
}

/// Replaces the URL's query without a reload or a history entry.
pub fn replace_query(query: &str) {
    let Some(w) = web_sys::window() else { return };
    let Ok(history) = w.history() else { return };
    let path = w.location().pathname().unwrap_or_else(|_| String::from("/"));
    let _ = history.replace_state_with_url(&JsValue::NULL, "", Some(&format!("{path}?{query}")));
}

/// Offers `text` as a file download.
pub fn download_text(name: &str, mime: &str, text: &str) {
    let parts = js_sys::Array::of1(&JsValue::from_str(text));
    let props = web_sys::BlobPropertyBag::new();
    props.set_type(mime);
    let Ok(blob) = web_sys::Blob::new_with_str_sequence_and_options(&parts, &props) else { return };
    let Ok(url) = web_sys::Url::create_object_url_with_blob(&blob) else { return };
    download_url(name, &url);
    let _ = web_sys::Url::revoke_object_url(&url);
}

/// Offers a URL (object or data URL) as a file download.
pub fn download_url(name: &str, url: &str) {
    let Some(doc) = web_sys::window().and_then(|w| w.document()) else { return };
    let Ok(a) = doc.create_element("a") else { return };
    let Ok(a) = a.dyn_into::<web_sys::HtmlAnchorElement>() else { return };
    a.set_href(url);
    a.set_download(name);
    a.click();
}

/// Decoded size in bytes of the `.wasm` files this global (the page, or a
/// worker) has loaded, from its Resource Timing entries.
pub fn wasm_bytes() -> Vec<(String, f64)> {
    let Ok(perf) = js_sys::Reflect::get(&js_sys::global(), &JsValue::from_str("performance")) else { return Vec::new() };
    let Ok(perf) = perf.dyn_into::<web_sys::Performance>() else { return Vec::new() };
    perf.get_entries_by_type("resource")
        .iter()
        .filter_map(|e| {
            let name = js_sys::Reflect::get(&e, &JsValue::from_str("name")).ok()?.as_string()?;
            let size = js_sys::Reflect::get(&e, &JsValue::from_str("decodedBodySize")).ok()?.as_f64()?;
            let file = name.rsplit('/').next()?.to_string();
            std::path::Path::new(&file).extension().is_some_and(|x| x == "wasm").then_some((file, size))
        })
        .collect()
}
