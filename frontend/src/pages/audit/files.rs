//! Frame files from an `<input type=file>` (files or a folder) and from a
//! drop (files and folders, walked with the File and Directory Entries API).

use leptos::prelude::*;
use leptos::task::spawn_local;
use wasm_bindgen::JsCast;

use super::state::{AuditState, Picked};
use crate::state::audit::is_frame_file;

fn picked(name: String, file: web_sys::File) -> Picked {
    Picked { name, bytes: file.size(), file }
}

/// The files of an `<input type=file>` (with their folder path when the
/// input picks a folder), split into frames and the names of the rest.
pub(super) fn from_input(input: &web_sys::HtmlInputElement) -> (Vec<Picked>, Vec<String>) {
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

pub(super) fn on_drop(state: &AuditState, ev: &web_sys::DragEvent) {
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
