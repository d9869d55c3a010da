//! Command-line flags (DESIGN.md section 2, fixed) and their refinement into
//! the validated settings of [`crate::settings`]: raw flags are parsed by
//! clap, then checked once here.

use std::path::{Path, PathBuf};

use anyhow::bail;
use cadet_api::RunParams;
use cadet_core::bench::experiments::BenchConfig;
use cadet_core::method::physics::Reach;
use cadet_core::method::stability::StabilityMode;
use cadet_core::method::tcm::RemovalOperator;
use cadet_core::params::DEFAULT_MIN_INFLUENCE_M;
use cadet_core::params::ParamError;
use cadet_core::{AuditParams, MinScore};
use clap::builder::PossibleValue;
use clap::{Parser, Subcommand, ValueEnum};

use crate::settings::{
    AuditSettings, BenchSettings, Device, EngineSettings, Format, Limits, ServeSettings, default_data_dir, default_static_dir, refuse_zeros,
};

#[derive(Debug, Parser)]
#[command(
    name = "cadet",
    version,
    about = "Physics-grounded causal auditing of end-to-end driving planners",
    long_about = "CADET finds the scene agents a frozen planner relies on although physics says they cannot \
                  matter (PCR), measures that reliance, and removes it at test time (TCM) - forward passes only."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Reproduce every synthetic table and figure of the paper on SpurGen.
    #[command(long_about = "Generates SpurGen scene sets (one per seed, plus the perception-noise sweep), audits \
        them with the four mock planners, runs every flagging criterion through the same TCM operator and \
        prints the paper's tables: composition, controlled comparison, probe design, planner x module matrix, \
        signal-fusion ablation, parameter sensitivity and TCM efficacy, as mean +/- sd over seeds; then \
        beyond the paper: removal operators, sigma modes, the generator's constants, the paper's every \
        number beside ours (naming any setting that is not the paper's protocol) and the timing. The noise \
        levels (0.5, 1.0, 1.5 m) and the sweep grids are the paper's, fixed.\n\n\
        --out DIR writes tables.md, bench.json, one CSV per table and the SVG figures (plane, scene, \
        largest_correction, comparison, sensitivity, matrix), replacing those of an earlier run as one set: \
        a run that fails leaves the earlier files as they were.\n\n\
        Exit status: 0 done; 1 the run failed (e.g. writing a file of --out failed); 2 a bad flag (an --out that is a file or under one too).\n\n\
        Examples:\n  cadet bench\n  cadet bench --seeds 5 --seed-base 1000 --format json > bench.json\n  \
        cadet bench --out results/   # tables.md, bench.json, one CSV per table, SVG figures")]
    Bench(BenchFlags),
    /// Audit an ONNX planning head over frame files: PCR flags, TCM plans, open-loop metrics.
    #[command(long_about = "Audits a planning head (ONNX, see DESIGN.md section 3) over cached per-frame features \
        (frame files, section 4). Each frame is planned under all its ablation masks in one batched call, then \
        under its TCM and probe masks in a second one, made only when a mask removes something (--removal zero, mean and prototype add a batch-1 call per \
        substituted set). Writes audit.jsonl (one record per frame), summary.json, \
        summary.md (the paper's real-planner tables) and SVG figures into --out.\n\n\
        Examples:\n  cadet frames synth --out frames/ && cadet audit --model fixtures/planted_head.onnx --frames frames/ --out audit/\n  \
        cadet audit --model head.onnx --frames a.safetensors b.safetensors --removal mean --workers 2\n\n\
        Exit codes: 0 every frame audited; 1 the audit failed, or some frames could not be audited (the others \
        are, and stderr and summary.md name each one with its reason); 2 bad flags.")]
    Audit(AuditFlags),
    /// Inspect, validate or synthesise frame files (one frame per .safetensors file).
    #[command(subcommand)]
    Frames(FramesCommand),
    /// Serve the workbench (static/dist) at http://ADDR/ and the audit API under /api: upload frames, stream results, keep every run.
    #[command(long_about = "Serves the workbench (static/dist) at http://ADDR/ and the audit API under /api (DESIGN.md section 2): \
        GET /api/models lists the heads in --models DIR; POST /api/audits (multipart: model, params, frames...) queues a run; \
        GET /api/audits/ID/events streams it (SSE, or NDJSON with Accept: application/x-ndjson; resume with Last-Event-ID); \
        every upload and result is kept in --data DIR, and a run interrupted by a restart resumes with POST /api/audits/ID/resume.\n\n\
        Examples:\n  cadet serve --models fixtures --data runs/\n  \
        CADET_TOKEN=secret cadet serve --addr 0.0.0.0:8080 --models heads/ --jobs 2 --queue 16")]
    Serve(ServeFlags),
}

/// `--addr`: an IP and port, or a host name and port resolved once (its
/// first IPv4 address, else its first: `localhost:8080` binds 127.0.0.1).
fn bind_address(text: &str) -> Result<std::net::SocketAddr, String> {
    use std::net::ToSocketAddrs;
    if let Ok(addr) = text.parse() {
        return Ok(addr);
    }
    let addrs: Vec<std::net::SocketAddr> =
        text.to_socket_addrs().map_err(|e| format!("`{text}` is not HOST:PORT with a host this machine resolves ({e})"))?.collect();
    addrs.iter().find(|a| a.is_ipv4()).or(addrs.first()).copied().ok_or_else(|| format!("`{text}` resolves to no address"))
}

#[derive(Debug, clap::Args)]
pub struct ServeFlags {
    /// Address to bind, HOST:PORT (an IP, or a name such as localhost); anything but loopback needs --token.
    #[arg(long, default_value = "127.0.0.1:8080", value_parser = bind_address)]
    pub addr: std::net::SocketAddr,
    /// The built workbench (default: static/dist).
    #[arg(long, value_name = "DIR")]
    pub static_dir: Option<PathBuf>,
    /// Bearer token the API requires (`Authorization: Bearer <token>`); needed to bind beyond loopback.
    #[arg(long, env = "CADET_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Planning heads offered by the API: the *.onnx files here, by file
    /// stem. Repeat for several directories (a name found twice is the first
    /// directory's head).
    #[arg(long, value_name = "DIR")]
    pub models: Vec<PathBuf>,
    /// Where runs are kept (SQLite database, uploads, reports) [default: $XDG_DATA_HOME/cadet or ~/.local/share/cadet].
    #[arg(long, value_name = "DIR")]
    pub data: Option<PathBuf>,
    /// ONNX sessions (threads) per run; default: one per core.
    #[arg(long)]
    pub workers: Option<usize>,
    /// Runs audited at once.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Runs that may wait beyond those; more get 503 with Retry-After.
    #[arg(long, default_value_t = 8)]
    pub queue: usize,
    /// Largest upload (one POST /api/audits body), MiB.
    #[arg(long, default_value_t = 1024)]
    pub max_upload_mb: u64,
    /// Largest frame file, MiB.
    #[arg(long, default_value_t = 64)]
    pub max_frame_mb: u64,
    /// Most frame files in one run.
    #[arg(long, default_value_t = 10_000)]
    pub max_frames: usize,
    /// Most agents (N) in one frame. `cadet audit`, `cadet frames` and the
    /// Python package take at most 4096: a run of larger frames here is one
    /// they cannot repeat.
    #[arg(long, default_value_t = 1024)]
    pub max_agents: usize,
    /// Time limit of an ordinary API request, seconds (event streams have none).
    #[arg(long, default_value_t = 30)]
    pub request_timeout_s: u64,
    /// Time limit of an upload (POST /api/audits, body included), seconds.
    #[arg(long, default_value_t = 600)]
    pub upload_timeout_s: u64,
    /// Time a client has to send a request's headers, seconds; a connection
    /// that has not sent them by then is closed.
    #[arg(long, default_value_t = 10)]
    pub header_timeout_s: u64,
    /// Slowest average rate an upload may arrive at, KiB/s, after its first
    /// 10 s; a slower one is refused (408) and its queue place given back, so
    /// slow clients cannot hold every place. 0: no minimum.
    #[arg(long, default_value_t = 64)]
    pub min_upload_kib_per_s: u64,
    /// On ctrl-c/SIGTERM, seconds running audits may take to finish before
    /// they are stopped at the next frame and marked interrupted (resumable).
    #[arg(long, default_value_t = 20)]
    pub shutdown_grace_s: u64,
    /// Allow cross-origin requests from this origin (repeatable; default: CORS off).
    #[arg(long = "cors-origin", value_name = "ORIGIN")]
    pub cors_origins: Vec<String>,
    /// ONNX Runtime intra-op threads per session, at most the machine's cores.
    #[arg(long, default_value_t = 1)]
    pub intra_threads: usize,
    /// Path of libonnxruntime.so (default: $ORT_DYLIB_PATH when set, and then only it; else .cache/onnxruntime/ here, then .cache/onnxruntime/ in the cadet binary's folder and up to three folders above it).
    #[arg(long, value_name = "PATH")]
    pub ort_lib: Option<PathBuf>,
}

impl ServeFlags {
    pub fn settings(&self) -> anyhow::Result<ServeSettings> {
        const MIB: u64 = 1 << 20;
        EngineSettings::check_intra_threads(self.intra_threads, "--intra-threads")?;
        let cors_origins = self
            .cors_origins
            .iter()
            .map(|o| {
                let ok = (o.starts_with("http://") || o.starts_with("https://")) && !o.ends_with('/');
                if !ok {
                    bail!("--cors-origin {o:?} must be an origin like https://example.org (scheme and host, no path)");
                }
                axum::http::HeaderValue::from_str(o).map_err(|_| anyhow::anyhow!("--cors-origin {o:?} is not a valid header value"))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        ServeSettings {
            addr: self.addr,
            static_dir: self.static_dir.clone().unwrap_or_else(default_static_dir),
            token: self.token.clone().filter(|t| !t.is_empty()),
            models: self.models.clone(),
            data: self.data.clone().unwrap_or_else(default_data_dir),
            engine: EngineSettings { ort_library: self.ort_lib.clone(), intra_threads: self.intra_threads, device: Device::Cpu },
            workers: self.workers.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)),
            jobs: self.jobs,
            queue: self.queue,
            limits: Limits {
                max_upload_bytes: usize::try_from(self.max_upload_mb.saturating_mul(MIB)).unwrap_or(usize::MAX),
                max_frame_bytes: self.max_frame_mb.saturating_mul(MIB),
                max_frames: self.max_frames,
                max_agents: self.max_agents,
                request_timeout: std::time::Duration::from_secs(self.request_timeout_s),
                upload_timeout: std::time::Duration::from_secs(self.upload_timeout_s),
                header_timeout: std::time::Duration::from_secs(self.header_timeout_s),
                min_upload_bytes_per_s: self.min_upload_kib_per_s.saturating_mul(1024),
            },
            cors_origins,
            shutdown_grace: std::time::Duration::from_secs(self.shutdown_grace_s),
        }
        .check()
    }
}

/// The PCR parameters, shared by every command that flags.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct ParamFlags {
    /// PCR flag threshold: flag when PCR > theta. In [0, 1]; PCR is clipped
    /// to [0, 1], so 1 flags nothing.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.5)]
    pub theta: f64,
    /// Physics-only baseline and CSI-rho probe set: rho < rho-lo. In [0, 1],
    /// at most --rho-hi.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.2)]
    pub rho_lo: f64,
    /// Hard gate: agents with rho >= rho-hi are protected, never flagged. In [0, 1].
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.6)]
    pub rho_hi: f64,
    /// Weight of the cross-environment stability term sigma (>= 0).
    #[arg(long = "lambda", allow_negative_numbers = true, default_value_t = 1.0)]
    pub lambda: f64,
    /// Minimum raw influence, metres of plan change: an agent whose ablation
    /// moves the plan less is not scored (no PCR, no flag from PCR,
    /// influence-only or invariance-only), however large its per-frame
    /// normalised influence.
    /// 0 scores every agent, as the paper does. >= 0.
    #[arg(long, allow_negative_numbers = true, default_value_t = DEFAULT_MIN_INFLUENCE_M)]
    pub min_influence_m: f64,
    /// How far ahead the physics prior reaches (corridor look-ahead and the
    /// TTC horizon T_max).
    #[arg(long, value_enum, default_value = "closing")]
    pub reach: ReachChoice,
}

impl ParamFlags {
    pub fn check(&self) -> anyhow::Result<AuditParams> {
        AuditParams::new(self.theta, self.rho_lo, self.rho_hi, self.lambda)
            .and_then(|p| p.with_min_influence_m(self.min_influence_m))
            .map_err(|e| anyhow::anyhow!(flag_words(&e)))
    }
}

/// A parameter's broken rule in the words of the command line: each
/// parameter by its flag (`rho_lo` → `--rho-lo`), as the user typed it.
pub fn flag_words(e: &ParamError) -> String {
    let flag = |name: &str| format!("--{}", name.replace('_', "-"));
    match e {
        ParamError::GateOrder { rho_lo, rho_hi } => format!("--rho-lo ({rho_lo}) must not exceed --rho-hi ({rho_hi})"),
        ParamError::SeedRange { seed_base, seeds } => format!(
            "--seed-base {seed_base} with --seeds {seeds} runs past the largest seed, 2^64 - 1: use a --seed-base of at most {}",
            ParamError::max_seed_base(*seeds)
        ),
        ParamError::NotUnit { name, .. }
        | ParamError::NotPositive { name, .. }
        | ParamError::Negative { name, .. }
        | ParamError::NotInRange { name, .. }
        | ParamError::TooSmall { name, .. }
        | ParamError::TooLarge { name, .. } => {
            // Each of these messages starts with the parameter's name.
            let message = e.to_string();
            format!("{}{}", flag(name), message.strip_prefix(name).unwrap_or(&message))
        }
    }
}

/// `--reach`: the physics prior's reach, by name, with its meaning.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReachChoice(pub Reach);

impl ReachChoice {
    /// [`Reach::ALL`], wrapped at compile time: clap wants a `&'static [Self]`,
    /// and a const loop keeps the list in one place (the core's).
    const ALL: [Self; Reach::ALL.len()] = {
        let mut all = [Self(Reach::ALL[0]); Reach::ALL.len()];
        let mut i = 1;
        while i < all.len() {
            all[i] = Self(Reach::ALL[i]);
            i += 1;
        }
        all
    };
}

impl ValueEnum for ReachChoice {
    fn value_variants<'a>() -> &'a [Self] {
        &Self::ALL
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.0.name()).help(self.0.describe()))
    }
}

/// `cadet audit --removal`: every operator, by its audit names (`mask`,
/// `zero`, `mean`, `prototype`; DESIGN.md section 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AuditRemoval(pub RemovalOperator);

impl ValueEnum for AuditRemoval {
    fn value_variants<'a>() -> &'a [Self] {
        &[Self(RemovalOperator::Null), Self(RemovalOperator::Zero), Self(RemovalOperator::Mean), Self(RemovalOperator::Prototype)]
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        // The bench's name is taken too, as the server's params take it.
        let value = PossibleValue::new(self.0.audit_name()).help(self.0.description());
        Some(if self.0.name() == self.0.audit_name() { value } else { value.alias(self.0.name()) })
    }
}

/// `cadet bench --removal`: every operator, by its bench names (`null`, ...).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BenchRemoval(pub RemovalOperator);

impl ValueEnum for BenchRemoval {
    fn value_variants<'a>() -> &'a [Self] {
        &[Self(RemovalOperator::Null), Self(RemovalOperator::Zero), Self(RemovalOperator::Mean), Self(RemovalOperator::Prototype)]
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        // The audit's name is taken too (`mask` for `null`).
        let value = PossibleValue::new(self.0.name()).help(self.0.description());
        Some(if self.0.name() == self.0.audit_name() { value } else { value.alias(self.0.audit_name()) })
    }
}

/// `--stability`: sigma's estimate, by name, with its one-line meaning.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StabilityChoice(pub StabilityMode);

impl ValueEnum for StabilityChoice {
    fn value_variants<'a>() -> &'a [Self] {
        &[Self(StabilityMode::None), Self(StabilityMode::Class), Self(StabilityMode::Rerender)]
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.0.name()).help(self.0.description()))
    }
}

/// `cadet audit --stability`: the modes recorded frames offer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AuditStability(pub StabilityMode);

impl ValueEnum for AuditStability {
    fn value_variants<'a>() -> &'a [Self] {
        &[Self(StabilityMode::None), Self(StabilityMode::Class)]
    }
    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.0.name()).help(self.0.description()))
    }
}

#[derive(Debug, clap::Args)]
pub struct AuditFlags {
    /// The planning head (.onnx).
    #[arg(long, value_name = "HEAD.onnx")]
    pub model: PathBuf,
    /// Frame files, or directories of *.safetensors frame files (a file named twice, or named
    /// and inside a named directory, is audited once).
    #[arg(long, required = true, num_args = 1.., value_name = "DIR|FILE")]
    pub frames: Vec<PathBuf>,
    /// Write audit.jsonl, summary.json, summary.md and figures here.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub params: ParamFlags,
    /// Audit only agents whose detection score (agent_score) is at least
    /// this, as the paper does on nuScenes; the others stay in the scene the
    /// head sees but are neither ablated nor scored (records: `audited`,
    /// `n_skipped`; summary: `agents_skipped`). 0 audits every agent. In [0, 1].
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.25)]
    pub min_score: f64,
    /// How TCM removes the flagged agents (and CSI-rho its deleted set).
    /// Each agent's influence is measured by dropping it (`mask`, the
    /// paper's removal operator) whatever this is: `zero`, `mean` and
    /// `prototype` are alternatives for the masking, not for the ablation.
    /// `prototype` averages the plan over 4 k-means prototypes of the set's
    /// agent queries (fitted on at most 4,096 of them, the same for the same
    /// files in any order), one head call per prototype and masked set, and
    /// reads every frame once more to fit them.
    #[arg(long, value_enum, default_value = "mask")]
    pub removal: AuditRemoval,
    /// How the stability term sigma is estimated over the frames
    /// (`rerender` needs SpurGen's renderer; it is `cadet bench`'s).
    #[arg(long, value_enum, default_value = "class")]
    pub stability: AuditStability,
    /// Execution device; cuda never falls back to the CPU silently.
    #[arg(long, value_enum, default_value_t = Device::Cpu)]
    pub device: Device,
    /// ONNX Runtime intra-op threads per session, at most the machine's cores (1 was fastest on 2-core machines).
    #[arg(long, default_value_t = 1)]
    pub intra_threads: usize,
    /// Frames audited in parallel (one session each); default: one per core.
    #[arg(long)]
    pub workers: Option<usize>,
    /// Path of libonnxruntime.so (default: $ORT_DYLIB_PATH when set, and then only it; else .cache/onnxruntime/ here, then .cache/onnxruntime/ in the cadet binary's folder and up to three folders above it).
    #[arg(long, value_name = "PATH")]
    pub ort_lib: Option<PathBuf>,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
    /// Skip the internal-effect diagnostic (each flagged frame's agents ablated
    /// again on top of the TCM mask; one more call per flagged frame).
    #[arg(long)]
    pub no_internal: bool,
}

/// An `--out` folder that is or could be made: not a file, and not under
/// one (a bad flag, exit 2, before any work; a folder the OS refuses to
/// create or write is found when the outputs are written).
pub fn check_out_dir(dir: &Path) -> anyhow::Result<()> {
    if dir.exists() && !dir.is_dir() {
        bail!("--out {} exists and is not a directory", dir.display());
    }
    if let Some(file) = dir.ancestors().skip(1).find(|a| !a.as_os_str().is_empty() && a.exists()).filter(|a| !a.is_dir()) {
        bail!("--out {} cannot be made: {} is a file, not a directory", dir.display(), file.display());
    }
    Ok(())
}

impl AuditFlags {
    pub fn settings(&self) -> anyhow::Result<AuditSettings> {
        let params = self.params.check()?;
        refuse_zeros(&[("--workers", self.workers.map_or(1, |w| w as u64))])?;
        EngineSettings::check_intra_threads(self.intra_threads, "--intra-threads")?;
        if let Some(dir) = &self.out {
            check_out_dir(dir)?;
        }
        let workers = self.workers.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get));
        Ok(AuditSettings {
            model: self.model.clone(),
            frames: self.frames.clone(),
            out: self.out.clone(),
            run: RunParams::new(
                params,
                MinScore::new(self.min_score).map_err(|e| anyhow::anyhow!(flag_words(&e)))?,
                self.removal.0,
                self.stability.0,
                !self.no_internal,
            )?
            .with_reach(self.params.reach.0),
            engine: EngineSettings { ort_library: self.ort_lib.clone(), intra_threads: self.intra_threads, device: self.device },
            workers,
            quiet: self.quiet,
        })
    }
}

#[derive(Debug, Subcommand)]
pub enum FramesCommand {
    /// Print a readable summary of frame files: id, environment, agents by class, ego velocity, the head's inputs.
    #[command(
        after_help = "Examples:\n  cadet frames inspect fixtures/frames/planted/frame_000.safetensors\n  cadet frames inspect fixtures/highway/frames"
    )]
    Inspect {
        /// Files or directories (directories: their *.safetensors files).
        #[arg(required = true, value_name = "FILE|DIR")]
        paths: Vec<PathBuf>,
    },
    /// Check frame files against the format; exit code 1 if any is invalid, listing every problem.
    #[command(
        after_help = "Examples:\n  cadet frames validate fixtures/frames/planted\n  cadet frames validate fixtures/malformed/*.safetensors"
    )]
    Validate {
        /// Files or directories (directories: their *.safetensors files).
        #[arg(required = true, value_name = "FILE|DIR")]
        paths: Vec<PathBuf>,
    },
    /// Export SpurGen scenes as frame files (agent features encode the physical attributes;
    /// ground-truth plan and future boxes included), to exercise the real-data path end to end.
    #[command(
        after_help = "Examples:\n  cadet frames synth --out synth --scenes 200\n  cadet frames synth --out noisy --seed 3 --noise 0.5\n  cadet audit --model fixtures/planted_head.onnx --frames synth --out audit"
    )]
    Synth {
        /// Output directory; files are named seed<SEED>-scene<k>.safetensors, k with four digits (seed0-scene0000.safetensors), and never overwritten.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// Number of scenes (at most 100000).
        #[arg(long, default_value_t = 60)]
        scenes: usize,
        /// SpurGen seed: the same seed and scene count give the same files.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Perception noise sigma, m (0 = clean; at most 100).
        #[arg(long, allow_negative_numbers = true, default_value_t = 0.0)]
        noise: f64,
    },
}

#[derive(Debug, clap::Args)]
pub struct BenchFlags {
    /// Number of seeds, 1 to 10000; results are the mean and sample sd over
    /// them (one seed: no sd).
    #[arg(long, default_value_t = 5)]
    pub seeds: usize,
    /// First seed; seeds are seed-base, seed-base + 1, ... (the last at most
    /// 2^64 - 1).
    #[arg(long, default_value_t = 0)]
    pub seed_base: u64,
    /// Scenes per seed, 3 to 1000000 (environments assigned round-robin:
    /// sunny, rain, night).
    #[arg(long, default_value_t = 400)]
    pub scenes: usize,
    #[command(flatten)]
    pub params: ParamFlags,
    /// TCM removal operator.
    #[arg(long, value_enum, default_value = "null")]
    pub removal: BenchRemoval,
    /// How the stability term sigma is estimated, for every table but the
    /// sigma-modes table (which shows all three). `none` is the paper's
    /// protocol and the one its numbers are compared under.
    #[arg(long, value_enum, default_value = "none")]
    pub stability: StabilityChoice,
    /// Output format on stdout.
    #[arg(long, value_enum, default_value_t = Format::Markdown)]
    pub format: Format,
    /// Also write tables.md, bench.json, one CSV per table and SVG figures into DIR.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// No progress lines on stderr.
    #[arg(long, short)]
    pub quiet: bool,
}

impl BenchFlags {
    pub fn settings(&self) -> anyhow::Result<BenchSettings> {
        let params = self.params.check()?;
        let removal = self.removal.0;
        let config = BenchConfig::new(self.seeds, self.seed_base, self.scenes, params, removal)
            .map_err(|e| anyhow::anyhow!(flag_words(&e)))?
            .with_stability(self.stability.0)
            .with_reach(self.params.reach.0);
        if let Some(dir) = &self.out {
            check_out_dir(dir)?;
        }
        Ok(BenchSettings { config, format: self.format, out: self.out.clone(), quiet: self.quiet })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bind_address_takes_an_ip_or_a_name_this_machine_resolves() {
        assert_eq!(bind_address("127.0.0.1:8080"), Ok("127.0.0.1:8080".parse().unwrap()));
        assert_eq!(bind_address("[::1]:9"), Ok("[::1]:9".parse().unwrap()));
        assert_eq!(bind_address("localhost:8080").map(|a| (a.ip().is_loopback(), a.port())), Ok((true, 8080)));
        assert!(bind_address("localhost").unwrap_err().contains("is not HOST:PORT"));
        assert!(bind_address("127.0.0.1:99999").is_err());
    }

    #[test]
    fn a_device_has_the_same_name_as_a_flag_and_in_python() {
        for device in Device::ALL {
            let cli = Cli::try_parse_from(["cadet", "audit", "--model", "m.onnx", "--frames", "f", "--device", device.name()])
                .expect("every device is a --device value");
            let Command::Audit(flags) = cli.command else { panic!("audit parsed as another command") };
            assert_eq!(flags.device, device);
            assert_eq!(Device::parse(device.name()), Ok(device));
        }
        assert_eq!(Device::parse("tpu").unwrap_err().to_string(), "device `tpu` is not one of cpu, cuda");
    }

    #[test]
    fn every_reach_of_the_core_parses_by_name_and_the_default_is_the_cores() {
        for reach in Reach::ALL {
            let cli = Cli::try_parse_from(["cadet", "bench", "--reach", reach.name()]).expect("a core reach parses");
            let Command::Bench(flags) = cli.command else { panic!("bench parsed as another command") };
            assert_eq!(flags.params.reach.0, reach);
        }
        let cli = Cli::try_parse_from(["cadet", "bench"]).expect("bench parses without flags");
        let Command::Bench(flags) = cli.command else { panic!("bench parsed as another command") };
        assert_eq!(flags.params.reach.0, Reach::default());
        let err = Cli::try_parse_from(["cadet", "bench", "--reach", "far"]).expect_err("an unknown reach is refused");
        let names = Reach::ALL.map(Reach::name).join(", ");
        assert!(err.to_string().contains(&format!("[possible values: {names}]")), "{err}");
    }
}
