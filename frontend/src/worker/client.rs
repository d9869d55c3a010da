//! Sends bench requests to the worker (or computes them on the main thread)
//! with at most one in flight: a change while one runs replaces the pending
//! request, so a slider drag costs one report after the drag, not one per step.

use std::cell::RefCell;
use std::rc::Rc;
use std::sync::Arc;

use cadet_core::bench::experiments::BenchConfig;
use wasm_bindgen::JsCast;
use wasm_bindgen::prelude::*;

use crate::state::workbench::{AppState, BenchMode, BenchState};
use crate::web;
use crate::worker::{Reply, parse_reply, request};
use leptos::prelude::*;

#[derive(Debug)]
struct Inner {
    state: AppState,
    worker: Option<web_sys::Worker>,
    /// The worker has said `ready` (messages sent before it has set its
    /// handler would be dropped).
    worker_ready: bool,
    next_id: u64,
    in_flight: Option<(u64, String)>,
    pending: Option<(BenchConfig, String)>,
    last: Option<BenchConfig>,
}

/// The page's bench client.
#[derive(Debug, Clone)]
pub struct BenchClient(Rc<RefCell<Inner>>);

impl BenchClient {
    pub fn new(state: AppState, mode: &BenchMode) -> Self {
        let client = Self(Rc::new(RefCell::new(Inner {
            state,
            worker: None,
            worker_ready: false,
            next_id: 1,
            in_flight: None,
            pending: None,
            last: None,
        })));
        if let BenchMode::Worker(url) = mode {
            client.start_worker(url);
        }
        client
    }

    fn start_worker(&self, url: &str) {
        let Ok(worker) = web_sys::Worker::new(url) else {
            log::warn!("bench worker could not start; computing tables on the main thread");
            return;
        };
        let me = self.clone();
        let onmessage = Closure::<dyn FnMut(web_sys::MessageEvent)>::new(move |ev: web_sys::MessageEvent| {
            let text = ev.data().as_string().unwrap_or_default();
            me.on_reply(parse_reply(&text));
        });
        worker.set_onmessage(Some(onmessage.as_ref().unchecked_ref()));
        onmessage.forget();
        let me = self.clone();
        let onerror = Closure::<dyn FnMut(web_sys::Event)>::new(move |_ev: web_sys::Event| {
            log::warn!("bench worker failed; computing tables on the main thread");
            me.fall_back();
        });
        worker.set_onerror(Some(onerror.as_ref().unchecked_ref()));
        onerror.forget();
        self.0.borrow_mut().worker = Some(worker);
    }

    /// The worker died: redo what it had in flight on the main thread.
    fn fall_back(&self) {
        let redo = {
            let mut inner = self.0.borrow_mut();
            inner.worker = None;
            inner.in_flight = None;
            let command = inner.pending.take().map(|p| p.1).unwrap_or_default();
            inner.last.take().map(|config| (config, command))
        };
        if let Some((config, command)) = redo {
            self.request(config, command);
        }
    }

    /// Asks for the report of `config` (nothing happens if it is the last one asked for).
    pub fn request(&self, config: BenchConfig, command: String) {
        let mut inner = self.0.borrow_mut();
        if inner.last == Some(config) {
            return;
        }
        inner.last = Some(config);
        if inner.in_flight.is_some() || (inner.worker.is_some() && !inner.worker_ready) {
            inner.pending = Some((config, command));
            inner.state.bench.set(BenchState::Running { command: inner.pending.as_ref().map(|p| p.1.clone()).unwrap_or_default() });
            return;
        }
        drop(inner);
        self.send(config, &command);
    }

    fn send(&self, config: BenchConfig, command: &str) {
        let mut inner = self.0.borrow_mut();
        let id = inner.next_id;
        inner.next_id += 1;
        inner.in_flight = Some((id, command.to_string()));
        inner.state.bench.set(BenchState::Running { command: command.to_string() });
        if let Some(worker) = &inner.worker
            && worker.post_message(&JsValue::from_str(&request(id, &config))).is_ok()
        {
            return;
        }
        let me = self.clone();
        drop(inner);
        leptos::task::spawn_local(async move {
            web::next_macrotask().await;
            let t0 = web::now_ms();
            let reply = match crate::state::bench::bench_view(&config) {
                Ok(view) => Ok(Reply::Report { id, ms: web::now_ms() - t0, view }),
                Err(e) => Ok(Reply::Failed { id, error: e.to_string() }),
            };
            me.on_reply(reply);
        });
    }

    fn on_reply(&self, reply: Result<Reply, String>) {
        let mut inner = self.0.borrow_mut();
        let state = inner.state;
        let in_worker = inner.worker.is_some();
        if let Ok(Reply::Ready { wasm }) = &reply {
            state.worker_wasm.set(wasm.clone());
            inner.worker_ready = true;
            let next = if inner.in_flight.is_none() { inner.pending.take() } else { None };
            drop(inner);
            if let Some((config, command)) = next {
                self.send(config, &command);
            }
            return;
        }
        let command = match (&reply, &inner.in_flight) {
            (Ok(Reply::Report { id, .. } | Reply::Failed { id, .. }), Some((want, command))) if id == want => command.clone(),
            (Err(_), Some((_, command))) => command.clone(),
            _ => return, // a reply to a request that was replaced
        };
        inner.in_flight = None;
        let next = inner.pending.take();
        drop(inner);
        match reply {
            Ok(Reply::Report { ms, view, .. }) => state.bench.set(BenchState::Done { view: Arc::new(view), ms, command, in_worker }),
            Ok(Reply::Failed { error, .. }) | Err(error) => state.bench.set(BenchState::Failed(error)),
            Ok(Reply::Ready { .. }) => {} // handled above
        }
        if let Some((config, command)) = next {
            self.send(config, &command);
        }
    }
}
