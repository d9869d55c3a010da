//! ONNX Runtime itself: where its library is found (it is loaded at run
//! time, `ort`'s load-dynamic), the one environment a process may have, and
//! the session settings (threads, optimisation level, the execution
//! provider; CUDA never falls back to the CPU silently).

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock, PoisonError};

use anyhow::{anyhow, bail};
use ort::environment::Environment;
use ort::session::Session;
use ort::session::builder::{GraphOptimizationLevel, SessionBuilder};

use crate::settings::{Device, EngineSettings};

/// The ONNX Runtime release this build's `ort` speaks to (api-31).
const ORT_VERSION: &str = "1.31.1";
const ORT_LIBRARY: &str = "libonnxruntime.so.1.31.1";

/// The environment, once one has started. Only a success is kept: a library
/// that was missing or would not load may be put right (or another path
/// given, as the Python package's `ort_lib` does) and the next head tries
/// again; ort itself keeps nothing of a failed load.
static ENVIRONMENT: OnceLock<Environment> = OnceLock::new();
/// The library the environment was loaded from.
static LOADED_FROM: OnceLock<PathBuf> = OnceLock::new();
/// Held while a load is tried, so two first heads load the library once.
static LOADING: Mutex<()> = Mutex::new(());

/// Candidate locations of the ONNX Runtime library, in order. A path the
/// user named (`--ort-lib`, `ort_lib=`, else a non-empty `ORT_DYLIB_PATH`)
/// is the only one: a typo in it must be an error, not a quiet fall back
/// to another library.
fn library_candidates(explicit: Option<&Path>) -> Vec<PathBuf> {
    if let Some(p) = explicit {
        return vec![p.to_path_buf()];
    }
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        return vec![PathBuf::from(p)];
    }
    let mut out = Vec::new();
    out.push(PathBuf::from(".cache/onnxruntime").join(ORT_LIBRARY));
    if let Ok(exe) = std::env::current_exe() {
        for dir in exe.ancestors().skip(1).take(4) {
            out.push(dir.join(".cache/onnxruntime").join(ORT_LIBRARY));
        }
    }
    out
}

/// The process-wide ONNX Runtime environment (ort allows one per process).
pub fn environment(explicit: Option<&Path>) -> anyhow::Result<&'static Environment> {
    if let Some(env) = ENVIRONMENT.get() {
        return already_loaded(env, explicit);
    }
    let _loading = LOADING.lock().unwrap_or_else(PoisonError::into_inner);
    if let Some(env) = ENVIRONMENT.get() {
        return already_loaded(env, explicit);
    }
    let candidates = library_candidates(explicit);
    let Some(path) = candidates.iter().find(|p| p.is_file()) else {
        bail!(
            "the ONNX Runtime library ({ORT_LIBRARY}) was not found; looked at {}. Run `scripts/setup.sh` (it unpacks it from \
             PyPI's onnxruntime=={ORT_VERSION} wheel into .cache/onnxruntime), or pass --ort-lib (Python: ort_lib=) / set ORT_DYLIB_PATH",
            candidates.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
        );
    };
    // Absolute: dlopen reads a name without a slash (`--ort-lib
    // libonnxruntime.so.1.31.1`) as a library to search the system's
    // folders for, not as the file here that was just found.
    let path = std::fs::canonicalize(path).unwrap_or_else(|_| path.clone());
    let builder = ort::init_from(&path).map_err(|e| anyhow!("cannot load ONNX Runtime from {}: {e}", path.display()))?;
    let env = builder.with_name("cadet").with_telemetry(false).build().map_err(|e| anyhow!("cannot start ONNX Runtime: {e}"))?;
    let _ = LOADED_FROM.set(path);
    Ok(ENVIRONMENT.get_or_init(|| env))
}

/// The environment already started, unless a library other than its own
/// was asked for: a process holds one ONNX Runtime, so another path would
/// be ignored without a word.
fn already_loaded(env: &'static Environment, explicit: Option<&Path>) -> anyhow::Result<&'static Environment> {
    let (Some(asked), Some(loaded)) = (explicit, LOADED_FROM.get()) else { return Ok(env) };
    if std::fs::canonicalize(asked).unwrap_or_else(|_| asked.to_path_buf()) == *loaded {
        return Ok(env);
    }
    bail!(
        "ONNX Runtime is already loaded in this process from {}; a process holds one, so {} cannot replace it: leave the library \
         path out, or use it in a new process",
        loaded.display(),
        asked.display()
    )
}

pub(super) fn session_builder(settings: &EngineSettings) -> anyhow::Result<SessionBuilder> {
    let env = environment(settings.ort_library.as_deref())?;
    let configure = || -> ort::Result<SessionBuilder> {
        Ok(Session::builder(env)?
            .with_intra_threads(settings.intra_threads.max(1))?
            .with_inter_threads(1)?
            .with_parallel_execution(false)?
            .with_optimization_level(GraphOptimizationLevel::Level3)?)
    };
    let builder = configure().map_err(|e| anyhow!("configuring the ONNX Runtime session: {e}"))?;
    match settings.device {
        Device::Cpu => Ok(builder),
        Device::Cuda => cuda(builder),
    }
}

#[cfg(feature = "cuda")]
fn cuda(builder: SessionBuilder) -> anyhow::Result<SessionBuilder> {
    use ort::ep;
    // error_on_failure: never fall back to the CPU silently.
    builder
        .with_execution_providers([ep::CUDA::default().with_device_id(0).build().error_on_failure()])
        .map_err(|e| anyhow!("the CUDA execution provider is not available: {e}"))
}

#[cfg(not(feature = "cuda"))]
fn cuda(_: SessionBuilder) -> anyhow::Result<SessionBuilder> {
    bail!("this build has no CUDA support: rebuild with `--features cuda` and use the onnxruntime-gpu library (see README)")
}
