//! `cadet serve`: the workbench (the Leptos app built into `static/dist`) at
//! `/`, and `/healthz`. Everything on the workbench page is computed in the
//! browser; the server only serves files (the audit API comes on top).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, bail};
use axum::Router;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Json, Response};
use axum::routing::get;
use serde_json::json;
use tower_http::services::ServeDir;

/// Validated `cadet serve` settings.
#[derive(Debug, Clone)]
pub struct ServeSettings {
    pub addr: SocketAddr,
    pub static_dir: PathBuf,
    pub token: Option<String>,
}

impl ServeSettings {
    /// Binding anything but loopback exposes the server: require a token.
    pub fn new(addr: SocketAddr, static_dir: Option<PathBuf>, token: Option<String>) -> anyhow::Result<Self> {
        if !addr.ip().is_loopback() && token.as_deref().is_none_or(str::is_empty) {
            bail!(
                "binding {addr} exposes the server beyond this machine: pass --token <secret> (clients send `Authorization: Bearer <secret>`), or bind 127.0.0.1"
            );
        }
        Ok(Self { addr, static_dir: static_dir.unwrap_or_else(default_static_dir), token })
    }
}

/// `static/dist` in the working directory, else next to the repository the
/// binary was built in.
pub fn default_static_dir() -> PathBuf {
    let local = PathBuf::from("static/dist");
    if local.is_dir() {
        return local;
    }
    std::env::current_exe()
        .ok()
        .and_then(|exe| exe.ancestors().skip(1).take(4).map(|d| d.join("static/dist")).find(|d| d.is_dir()))
        .unwrap_or(local)
}

/// One JSON error shape for every failure: `{"error": {"code", "message"}}`.
#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub code: &'static str,
    pub message: String,
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, Json(json!({ "error": { "code": self.code, "message": self.message } }))).into_response()
    }
}

async fn not_built() -> ApiError {
    ApiError {
        status: StatusCode::NOT_FOUND,
        code: "not_found",
        message: "no such page; if this is the workbench, it is not built yet: run `scripts/setup-web.sh` then `trunk build`".into(),
    }
}

/// The router, separate from binding so tests can drive it in-process.
pub fn app(static_dir: &Path) -> Router {
    let files = ServeDir::new(static_dir)
        .append_index_html_on_directories(true)
        .fallback(axum::handler::HandlerWithoutStateExt::into_service(not_built));
    Router::new().route("/healthz", get(|| async { "ok" })).fallback_service(files)
}

/// Serves until ctrl-c or SIGTERM, then drains for at most 10 s.
pub fn run(settings: &ServeSettings) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting the async runtime")?;
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(settings.addr).await.with_context(|| format!("binding {}", settings.addr))?;
        let addr = listener.local_addr()?;
        if !settings.static_dir.join("index.html").is_file() {
            eprintln!("cadet serve: warning: {} has no index.html (build the workbench with `trunk build`)", settings.static_dir.display());
        }
        eprintln!("cadet serve: workbench at http://{addr}/ (ctrl-c to stop)");
        let server = axum::serve(listener, app(&settings.static_dir)).with_graceful_shutdown(shutdown_signal());
        server.await.context("serving")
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
