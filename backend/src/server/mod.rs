//! `cadet serve`: the workbench (the Leptos app built into `static/dist`)
//! at `/`, and the audit API under `/api` (DESIGN.md section 2): planning
//! heads from `--models DIR`, runs uploaded as frame files, audited in a
//! bounded queue, every result kept in `--data DIR` and streamed as
//! Server-Sent Events or NDJSON.
//!
//! | module | role |
//! |---|---|
//! | `routes` | the `/api` router: routes, per-route body and time limits, auth |
//! | `handlers` | one function per route |
//! | `upload` | reading a multipart upload, part by part |
//! | `intake` | receiving an upload: checks, storage and the early ablation stage while it arrives |
//! | `listen` | the accept loop: a deadline for request heads, graceful shutdown |
//! | `state` | what the handlers share |
//! | `error` | the error of every failure, one variant per code, as JSON |
//! | `models` | the models directory, contract-checked heads, session reuse |
//! | `runs` | queue, executors, the events a run commits |
//! | `store` | SQLite database and files under the data directory |

mod error;
mod handlers;
mod intake;
mod listen;
mod models;
mod routes;
pub mod runs;
mod state;
pub mod store;
mod upload;

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use axum::Router;
use axum::http::{HeaderName, HeaderValue, Method, header};
use tower_http::cors::CorsLayer;
use tower_http::services::ServeDir;

pub use error::ApiError;
pub use state::ApiState;

use crate::settings::ServeSettings;

/// Runs blocking work (SQLite, model loading, file reads) off the async runtime.
async fn blocking<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f).await.map_err(ApiError::internal)
}

/// A path that is no file of the workbench; where the workbench itself is
/// missing (no index.html), how to build it.
fn no_such_page(built: bool) -> ApiError {
    if built {
        ApiError::NotFound("no such page (the workbench is at /, the audit API under /api)".into())
    } else {
        ApiError::NotFound(
            "no such page; if this is the workbench, it is not built yet: run `scripts/setup-web.sh` then `trunk build`".into(),
        )
    }
}

/// The router, separate from binding so tests can drive it in-process:
/// the API (when given) and the static workbench for everything else.
pub fn app(static_dir: &Path, api: Option<Arc<ApiState>>, cors_origins: &[HeaderValue]) -> Router {
    // Looked up at each miss: the workbench may be built while the server runs.
    let index = static_dir.join("index.html");
    let files = ServeDir::new(static_dir).append_index_html_on_directories(true).fallback(
        axum::handler::HandlerWithoutStateExt::into_service(move || {
            let built = index.is_file();
            async move { no_such_page(built) }
        }),
    );
    let router = Router::new()
        .route("/healthz", axum::routing::get(|| async { "ok" }))
        .method_not_allowed_fallback(|| async { error::ApiError::MethodNotAllowed });
    let router = match api {
        Some(state) => router.merge(routes::api_routes(state)),
        None => router,
    };
    let router = router.fallback_service(files);
    if cors_origins.is_empty() {
        return router;
    }
    router.layer(
        CorsLayer::new().allow_origin(cors_origins.to_vec()).allow_methods([Method::GET, Method::POST, Method::DELETE]).allow_headers([
            header::AUTHORIZATION,
            header::CONTENT_TYPE,
            header::ACCEPT,
            HeaderName::from_static("last-event-id"),
        ]),
    )
}

/// Opens the store (marking runs a previous process left unfinished as
/// interrupted) and builds the API state.
pub fn open_api(settings: &ServeSettings, shutdown: tokio::sync::watch::Receiver<bool>) -> anyhow::Result<Arc<ApiState>> {
    let store =
        Arc::new(store::Store::open(&settings.data).with_context(|| format!("opening the data directory {}", settings.data.display()))?);
    let interrupted = store.recover(runs::now_ms()).context("recovering runs")?;
    if !interrupted.is_empty() {
        eprintln!(
            "cadet serve: {} run(s) were unfinished when the server last stopped and are marked interrupted (POST /api/audits/ID/resume): {}",
            interrupted.len(),
            interrupted.join(", ")
        );
    }
    let catalog = Arc::new(models::Catalog::new(settings.models.clone(), settings.engine.clone()));
    let runner = runs::Runner::new(Arc::clone(&store), settings.engine.clone(), settings.workers, settings.jobs, settings.queue);
    Ok(Arc::new(ApiState { store, catalog, runner, limits: settings.limits, token: settings.token.clone(), shutdown }))
}

/// Serves until ctrl-c or SIGTERM; then refuses new runs, lets running ones
/// finish for the grace period (or stops and marks them interrupted), ends
/// the open streams and drains connections.
pub fn run(settings: &ServeSettings) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting the async runtime")?;
    runtime.block_on(async {
        let (stop_streams, shutdown) = tokio::sync::watch::channel(false);
        let state = open_api(settings, shutdown)?;
        let listener = tokio::net::TcpListener::bind(settings.addr).await.with_context(|| format!("binding {}", settings.addr))?;
        let addr = listener.local_addr()?;
        if !settings.static_dir.join("index.html").is_file() {
            eprintln!("cadet serve: warning: {} has no index.html (build the workbench with `trunk build`)", settings.static_dir.display());
        }
        if settings.models.is_empty() {
            eprintln!("cadet serve: no --models DIR: the audit API offers no planning heads");
        } else {
            let catalog = Arc::clone(&state.catalog);
            let offered = tokio::task::spawn_blocking(move || catalog.scan()).await.unwrap_or_default();
            let names: Vec<&str> = offered.iter().map(|m| m.name.as_str()).collect();
            let dirs: Vec<String> = settings.models.iter().map(|d| d.display().to_string()).collect();
            eprintln!(
                "cadet serve: models from {}: {}",
                dirs.join(", "),
                if names.is_empty() { "none".to_string() } else { names.join(", ") }
            );
        }
        eprintln!("cadet serve: data in {}", settings.data.display());
        eprintln!("cadet serve: workbench at http://{addr}/ (ctrl-c to stop)");
        let runner = Arc::clone(&state.runner);
        let grace = settings.shutdown_grace;
        let stop = async move {
            shutdown_signal().await;
            runner.shutdown(grace).await;
            let _ = stop_streams.send(true);
        };
        let router = app(&settings.static_dir, Some(state), &settings.cors_origins);
        listen::serve(listener, router, settings.limits.header_timeout, stop).await;
        anyhow::Ok(())
    })?;
    runtime.shutdown_timeout(Duration::from_secs(10));
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = terminate => {},
    }
    eprintln!("cadet serve: shutting down");
}
