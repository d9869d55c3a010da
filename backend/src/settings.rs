//! Every validated setting of the `cadet` binary, in one place: what the
//! flags ([`crate::cli`]) are refined into, checked once, and what the
//! commands, the engine and the server take.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::bail;
use axum::http::HeaderValue;
use cadet_api::RunParams;
use cadet_core::bench::experiments::BenchConfig;
use clap::ValueEnum;

use crate::frames::FrameLimits;

// ---------------------------------------------------------------- bench

/// Validated `cadet bench` settings.
#[derive(Debug, Clone)]
pub struct BenchSettings {
    pub config: BenchConfig,
    pub format: Format,
    pub out: Option<PathBuf>,
    pub quiet: bool,
}

/// What `cadet bench` prints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    Markdown,
    Json,
}

// ---------------------------------------------------------------- audit

/// Validated `cadet audit` settings.
#[derive(Debug, Clone)]
pub struct AuditSettings {
    pub model: PathBuf,
    pub frames: Vec<PathBuf>,
    pub out: Option<PathBuf>,
    /// PCR's parameters, the removal operator, the internal-effect diagnostic:
    /// the same parameters as a server run's.
    pub run: RunParams,
    pub engine: EngineSettings,
    pub workers: usize,
    pub quiet: bool,
}

// ---------------------------------------------------------------- engine

/// Where to run the head.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Device {
    Cpu,
    Cuda,
}

impl Device {
    pub const ALL: [Self; 2] = [Self::Cpu, Self::Cuda];

    /// The flag's value (`--device`) and Python's `device=`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Cpu => "cpu",
            Self::Cuda => "cuda",
        }
    }

    /// By name, or why not (every name listed).
    pub fn parse(name: &str) -> Result<Self, cadet_core::UnknownName> {
        Self::ALL
            .into_iter()
            .find(|d| d.name() == name)
            .ok_or_else(|| cadet_core::UnknownName::new("device", name, Self::ALL.map(Self::name)))
    }
}

/// Engine settings.
#[derive(Debug, Clone)]
pub struct EngineSettings {
    pub ort_library: Option<PathBuf>,
    pub intra_threads: usize,
    pub device: Device,
}

impl EngineSettings {
    /// ONNX Runtime's threads per session, as `name` (the flag or argument)
    /// gave them: at least 1 and at most the machine's cores. More only
    /// contend, and thousands of them took minutes and gigabytes to start.
    pub fn check_intra_threads(threads: usize, name: &str) -> anyhow::Result<usize> {
        let cores = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
        if threads == 0 {
            bail!("{name} must be at least 1, got 0");
        }
        if threads > cores {
            let cores_text = if cores == 1 { String::from("1 core") } else { format!("{cores} cores") };
            bail!("{name} {threads} is more threads than this machine's {cores_text}, which would only contend; use at most {cores}");
        }
        Ok(threads)
    }
}

/// The flags among `flags` (name, value) that are 0, as one message.
pub fn refuse_zeros(flags: &[(&str, u64)]) -> anyhow::Result<()> {
    let zeros: Vec<&str> = flags.iter().filter(|(_, v)| *v == 0).map(|(name, _)| *name).collect();
    match zeros.as_slice() {
        [] => Ok(()),
        [one] => bail!("{one} must be at least 1, got 0"),
        many => bail!("{} must each be at least 1, got 0", many.join(", ")),
    }
}

// ---------------------------------------------------------------- serve

/// Validated `cadet serve` settings.
#[derive(Debug, Clone)]
pub struct ServeSettings {
    pub addr: SocketAddr,
    pub static_dir: PathBuf,
    pub token: Option<String>,
    /// Directories of planning heads, in order (a name is the first one's).
    pub models: Vec<PathBuf>,
    pub data: PathBuf,
    pub engine: EngineSettings,
    /// ONNX sessions per run.
    pub workers: usize,
    /// Runs at once.
    pub jobs: usize,
    /// Runs waiting beyond those.
    pub queue: usize,
    pub limits: Limits,
    /// Origins allowed cross-origin requests (none: CORS off).
    pub cors_origins: Vec<HeaderValue>,
    /// On ctrl-c/SIGTERM, how long running audits may take to finish before
    /// they are stopped and marked interrupted.
    pub shutdown_grace: Duration,
}

impl ServeSettings {
    /// Binding anything but loopback exposes the server: require a token.
    pub fn check(self) -> anyhow::Result<Self> {
        if let Some(token) = &self.token
            && token.trim() != token
        {
            // HTTP trims a header's value: no client could send it.
            bail!("--token (or CADET_TOKEN) begins or ends with white space, which no client can send in a header; remove it");
        }
        if !self.addr.ip().is_loopback() && self.token.as_deref().is_none_or(str::is_empty) {
            bail!(
                "binding {} exposes the server beyond this machine: pass --token <secret> (clients send `Authorization: Bearer <secret>`), or bind 127.0.0.1",
                self.addr
            );
        }
        if let Some(dir) = self.models.iter().find(|d| !d.is_dir()) {
            bail!("--models {} is not a directory", dir.display());
        }
        if self.data.exists() && !self.data.is_dir() {
            bail!("--data {} exists and is not a directory: the server keeps its runs in a folder", self.data.display());
        }
        // Every zero among the flags in one message, named as the flags are
        // (a byte or second limit is 0 exactly when its flag was).
        let limits = &self.limits;
        refuse_zeros(&[
            ("--max-upload-mb", limits.max_upload_bytes as u64),
            ("--max-frame-mb", limits.max_frame_bytes),
            ("--max-frames", limits.max_frames as u64),
            ("--max-agents", limits.max_agents as u64),
            ("--request-timeout-s", limits.request_timeout.as_secs()),
            ("--upload-timeout-s", limits.upload_timeout.as_secs()),
            ("--header-timeout-s", limits.header_timeout.as_secs()),
            ("--workers", self.workers as u64),
            ("--jobs", self.jobs as u64),
        ])?;
        Ok(self)
    }
}

/// `$XDG_DATA_HOME/cadet`, else `~/.local/share/cadet`, else `./cadet-data`.
pub fn default_data_dir() -> PathBuf {
    std::env::var_os("XDG_DATA_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").filter(|v| !v.is_empty()).map(|h| PathBuf::from(h).join(".local/share")))
        .map_or_else(|| PathBuf::from("cadet-data"), |d| d.join("cadet"))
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

/// What one request may carry.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Whole `POST /api/audits` body.
    pub max_upload_bytes: usize,
    /// One frame file.
    pub max_frame_bytes: u64,
    /// Frame files per run.
    pub max_frames: usize,
    /// Agents per frame (N).
    pub max_agents: usize,
    /// Every request but uploads and event streams.
    pub request_timeout: Duration,
    /// `POST /api/audits`, body included.
    pub upload_timeout: Duration,
    /// Reading a request's headers.
    pub header_timeout: Duration,
    /// Slowest average upload rate after [`UPLOAD_GRACE`]; 0: none.
    pub min_upload_bytes_per_s: u64,
}

/// How long an upload may take before its rate is held to
/// [`Limits::min_upload_bytes_per_s`] (a connection's slow start, the first
/// parts' headers).
pub const UPLOAD_GRACE: Duration = Duration::from_secs(10);

impl Limits {
    pub fn frame_limits(&self) -> FrameLimits {
        FrameLimits { max_agents: self.max_agents, max_file_bytes: self.max_frame_bytes }
    }
}
