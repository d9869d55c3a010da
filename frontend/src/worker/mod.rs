//! The bench worker's protocol: the page posts the bench settings as JSON
//! text, the worker answers with the bench report's view (its tables and
//! JSON, [`crate::state::bench::BenchView`]) and the time it took.
//!
//! Request: `{"id", "seeds", "seed_base", "scenes", "theta", "rho_lo",
//! "rho_hi", "lambda", "removal", "stability", "reach", "min_influence_m"}`.
//! Reply: `{"id", "ok": true, "ms", "view"}` or `{"id", "ok": false,
//! "error"}`; on start the worker posts
//! `{"ready": true, "wasm": [[file, bytes], ...]}` (its own wasm, for the
//! page's size line: the page cannot see what a worker loaded).

#[cfg(target_arch = "wasm32")]
pub mod client;

use cadet_core::AuditParams;
use cadet_core::bench::experiments::BenchConfig;
use cadet_core::method::physics::Reach;
use cadet_core::method::stability::StabilityMode;
use cadet_core::method::tcm::RemovalOperator;
use serde_json::{Value, json};

use crate::state::bench::BenchView;

/// The request for `config`, tagged `id`.
pub fn request(id: u64, config: &BenchConfig) -> String {
    let p = config.params();
    json!({
        "id": id,
        "seeds": config.seeds(),
        "seed_base": config.seed_base(),
        "scenes": config.scenes(),
        "theta": p.theta(),
        "rho_lo": p.rho_lo(),
        "rho_hi": p.rho_hi(),
        "lambda": p.lambda(),
        "removal": config.removal().name(),
        "stability": config.stability().name(),
        "reach": config.reach().name(),
        "min_influence_m": p.min_influence_m(),
    })
    .to_string()
}

/// Parses a request back into its id and a validated configuration.
pub fn parse_request(text: &str) -> Result<(u64, BenchConfig), String> {
    let v: Value = serde_json::from_str(text).map_err(|e| format!("request is not JSON: {e}"))?;
    let id = v.get("id").and_then(Value::as_u64).ok_or("request has no id")?;
    let f = |k: &str| v.get(k).and_then(Value::as_f64).ok_or(format!("request has no number {k:?}"));
    let u = |k: &str| v.get(k).and_then(Value::as_u64).ok_or(format!("request has no whole number {k:?}"));
    let floor_m = f("min_influence_m")?;
    let params = AuditParams::new(f("theta")?, f("rho_lo")?, f("rho_hi")?, f("lambda")?)
        .and_then(|p| p.with_min_influence_m(floor_m))
        .map_err(|e| e.to_string())?;
    let removal =
        v.get("removal").and_then(Value::as_str).and_then(RemovalOperator::from_name).ok_or("request has no valid removal operator")?;
    let stability =
        v.get("stability").and_then(Value::as_str).and_then(StabilityMode::from_name).ok_or("request has no valid stability mode")?;
    let config = BenchConfig::new(u("seeds")? as usize, u("seed_base")?, u("scenes")? as usize, params, removal)
        .map_err(|e| e.to_string())?
        .with_stability(stability)
        .with_reach(v.get("reach").and_then(Value::as_str).and_then(Reach::from_name).ok_or("request has no valid reach")?);
    Ok((id, config))
}

/// Answers one request; `now_ms` is the worker's clock.
pub fn handle(text: &str, now_ms: impl Fn() -> f64) -> String {
    let id = serde_json::from_str::<Value>(text).ok().and_then(|v| v.get("id").and_then(Value::as_u64)).unwrap_or(0);
    match parse_request(text) {
        Err(error) => json!({"id": id, "ok": false, "error": error}).to_string(),
        Ok((id, config)) => {
            let t0 = now_ms();
            match crate::state::bench::bench_view(&config) {
                Ok(view) => json!({"id": id, "ok": true, "ms": now_ms() - t0, "view": view}).to_string(),
                Err(e) => json!({"id": id, "ok": false, "error": e.to_string()}).to_string(),
            }
        }
    }
}

/// The worker's first message.
pub fn ready(wasm: &[(String, f64)]) -> String {
    json!({"ready": true, "wasm": wasm}).to_string()
}

/// A parsed reply.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    /// The worker listens; the sizes of the wasm it loaded.
    Ready {
        wasm: Vec<(String, f64)>,
    },
    Report {
        id: u64,
        ms: f64,
        view: BenchView,
    },
    Failed {
        id: u64,
        error: String,
    },
}

/// A reply as the worker writes it. Read straight from the text: going
/// through `serde_json::Value` would compile the report's deserializers a
/// second time into the page's wasm.
#[derive(serde::Deserialize)]
struct ReplyWire {
    #[serde(default)]
    ready: bool,
    #[serde(default)]
    wasm: Vec<(String, f64)>,
    id: Option<u64>,
    #[serde(default)]
    ok: bool,
    ms: Option<f64>,
    view: Option<BenchView>,
    error: Option<String>,
}

pub fn parse_reply(text: &str) -> Result<Reply, String> {
    let reply: ReplyWire = serde_json::from_str(text).map_err(|e| format!("the reply is unreadable: {e}"))?;
    if reply.ready {
        return Ok(Reply::Ready { wasm: reply.wasm });
    }
    let id = reply.id.ok_or("reply has no id")?;
    if reply.ok {
        let ms = reply.ms.ok_or("reply has no time")?;
        let view = reply.view.ok_or("reply has no report")?;
        Ok(Reply::Report { id, ms, view })
    } else {
        Ok(Reply::Failed { id, error: reply.error.unwrap_or_else(|| String::from("unknown error")) })
    }
}

/// The worker's entry point: answers every message, posts `ready` once.
#[cfg(target_arch = "wasm32")]
pub fn start() {
    use wasm_bindgen::JsCast;
    use wasm_bindgen::prelude::*;
    let scope: web_sys::DedicatedWorkerGlobalScope = js_sys::global().unchecked_into();
    let reply_scope = scope.clone();
    let onmessage = Closure::<dyn FnMut(web_sys::MessageEvent)>::new(move |ev: web_sys::MessageEvent| {
        let clock = |s: &web_sys::DedicatedWorkerGlobalScope| s.performance().map_or(0.0, |p| p.now());
        let text = ev.data().as_string().unwrap_or_default();
        let reply = handle(&text, || clock(&reply_scope));
        let _ = reply_scope.post_message(&JsValue::from_str(&reply));
    });
    scope.set_onmessage(Some(onmessage.as_ref().unchecked_ref()));
    onmessage.forget();
    let _ = scope.post_message(&JsValue::from_str(&ready(&crate::web::wasm_bytes())));
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn a_request_round_trips_and_a_reply_carries_the_report() {
        let config = BenchConfig::new(1, 4, 12, AuditParams::new(0.4, 0.1, 0.7, 0.5).unwrap(), RemovalOperator::Mean).unwrap();
        let text = request(9, &config);
        assert_eq!(parse_request(&text).unwrap(), (9, config));
        let reply = handle(&text, || 0.0);
        let Reply::Report { id, view, .. } = parse_reply(&reply).unwrap() else { panic!("{reply}") };
        assert_eq!(id, 9);
        assert_eq!(view, crate::state::bench::bench_view(&config).unwrap());
    }

    #[test]
    fn the_ready_message_carries_the_wasm_sizes() {
        let wasm = vec![(String::from("bench-worker_bg.wasm"), 224_370.0)];
        assert_eq!(parse_reply(&ready(&wasm)).unwrap(), Reply::Ready { wasm });
    }

    #[test]
    fn a_bad_request_is_answered_with_the_rule() {
        let reply = handle(
            r#"{"id": 2, "seeds": 1, "seed_base": 0, "scenes": 1, "theta": 0.5, "rho_lo": 0.2, "rho_hi": 0.6, "lambda": 1, "removal": "null", "stability": "none", "reach": "speed", "min_influence_m": 0}"#,
            || 0.0,
        );
        assert!(matches!(parse_reply(&reply).unwrap(), Reply::Failed { id: 2, error } if error.contains("scenes")));
    }
}
