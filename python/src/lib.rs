//! `cadet._cadet`: CADET's Rust engine for the `cadet` Python package. It
//! binds what already exists - the frame reader and writer
//! (`cadet_server::frames`), the ONNX head (`cadet_server::engine`), the
//! streaming two-stage audit and the one-frame audit (`cadet_server::runner`,
//! `cadet_server::commands::audit`), SpurGen and the bench (`cadet_core`) -
//! and re-implements nothing. Structured results cross as JSON text (the
//! very bytes `cadet audit` writes), which `cadet/__init__.py` turns into
//! dicts; tensors cross as numpy arrays. Every long call releases the GIL.

#![allow(clippy::needless_pass_by_value, reason = "pyo3 hands a function its arguments as owned values")]

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use cadet_api::{ModelInfo, RunParams};
use cadet_core::bench::experiments::{BenchConfig, bench_report};
use cadet_core::bench::spurgen::{SpurGenConfig, generate};
use cadet_core::method::physics::{PhysicsConfig, Reach};
use cadet_core::method::stability::StabilityMode;
use cadet_core::method::tcm::RemovalOperator;
use cadet_core::planner::{Fill, Planner, RemovalBatch};
use cadet_core::record::FrameRecord;
use cadet_core::{AuditParams, ParamError};
use cadet_server::commands::audit::{AuditOutcome, run_keeping, write_out};
use cadet_server::engine::{LoadError, OnnxPlanner};
use cadet_server::frames::write::{frame_in_memory, write_frame as write_frame_file};
use cadet_server::frames::{Frame, FrameLimits, Problem, Tensor, Values, read_frame as read_frame_file};
use cadet_server::runner::{FramesError, OnlineAudit, OnlineError};
use cadet_server::settings::{AuditSettings, Device, EngineSettings};
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyException, PyFileNotFoundError, PyIsADirectoryError, PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

create_exception!(
    // The importable path: a worker process unpickles the error by it.
    cadet._cadet,
    CadetError,
    PyException,
    "The base of CADET's own errors: FrameError (a frame file) and ContractError (a head, or a frame that does not fit it)."
);
create_exception!(
    cadet._cadet,
    FrameError,
    CadetError,
    "A frame file is malformed or does not fit the frame contract (DESIGN.md section 4); the message names the file and every problem."
);
create_exception!(
    cadet._cadet,
    ContractError,
    CadetError,
    "A planning head does not fit the ONNX head contract (DESIGN.md section 3), or a frame does not fit the head; the message names every violation."
);

// ---------------------------------------------------------------- frames

/// A validated frame file: its metadata, and every tensor as a numpy array.
#[pyclass(module = "cadet._cadet", frozen)]
struct PyFrame {
    frame: Frame,
    /// Built by `make_frame`: `frame.path` is only a label (its frame id),
    /// no file to audit.
    in_memory: bool,
}

fn tensor_to_numpy<'py>(py: Python<'py>, t: &Tensor) -> PyResult<Bound<'py, PyAny>> {
    let shape = t.shape.clone();
    Ok(match &t.values {
        Values::F32(v) => PyArray1::from_vec(py, v.clone()).reshape(shape)?.into_any(),
        Values::I64(v) => PyArray1::from_vec(py, v.clone()).reshape(shape)?.into_any(),
        Values::U8(v) => PyArray1::from_vec(py, v.clone()).reshape(shape)?.into_any(),
        Values::Bool(v) => PyArray1::from_vec(py, v.clone()).reshape(shape)?.into_any(),
    })
}

#[pymethods]
impl PyFrame {
    /// The file the frame was read from or written to; `None` for a frame
    /// built in memory.
    #[getter]
    fn path(&self) -> Option<String> {
        (!self.in_memory).then(|| self.frame.path.display().to_string())
    }
    #[getter]
    fn frame_id(&self) -> &str {
        &self.frame.frame_id
    }
    #[getter]
    fn environment(&self) -> &str {
        &self.frame.environment
    }
    #[getter]
    fn class_names(&self) -> Vec<String> {
        self.frame.class_names.clone()
    }
    #[getter]
    fn timestep_s(&self) -> f64 {
        self.frame.timestep_s
    }
    #[getter]
    fn n_agents(&self) -> usize {
        self.frame.agents.len()
    }
    #[getter]
    fn metadata(&self) -> BTreeMap<String, String> {
        self.frame.metadata.iter().map(|(k, v)| (k.clone(), v.clone())).collect()
    }
    /// Every tensor of the file by name, as numpy arrays (copies).
    #[getter]
    fn tensors<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        for (name, t) in &self.frame.inputs {
            out.set_item(name, tensor_to_numpy(py, t)?)?;
        }
        Ok(out)
    }
    /// One tensor by name, or `None`.
    fn tensor<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Option<Bound<'py, PyAny>>> {
        self.frame.inputs.get(name).map(|t| tensor_to_numpy(py, t)).transpose()
    }
    fn __repr__(&self) -> String {
        format!(
            "Frame({}, frame_id={:?}, environment={:?}, agents={}, tensors={:?})",
            if self.in_memory { "in memory".to_owned() } else { format!("{:?}", self.frame.path.display().to_string()) },
            self.frame.frame_id,
            self.frame.environment,
            self.frame.agents.len(),
            self.frame.inputs.keys().collect::<Vec<_>>()
        )
    }
}

#[pyfunction]
fn read_frame(py: Python<'_>, path: PathBuf) -> PyResult<PyFrame> {
    existing_file(&path, "frame", "a frame file")?;
    let frame = py.detach(|| read_frame_file(&path, &FrameLimits::default())).map_err(|e| FrameError::new_err(e.to_string()))?;
    Ok(PyFrame { frame, in_memory: false })
}

/// Python's own errors for a path that is no file (`what` is `head` or
/// `frame`; the engine's words otherwise, as a CadetError).
fn existing_file(path: &Path, what: &str, file: &str) -> PyResult<()> {
    if path.is_dir() {
        return Err(PyIsADirectoryError::new_err(format!("{what} {} is a directory, not {file}", path.display())));
    }
    if !path.exists() {
        return Err(PyFileNotFoundError::new_err(format!("{what} {} does not exist", path.display())));
    }
    Ok(())
}

/// A numpy array as a frame tensor: f32, i64, u8 or bool, read in place
/// when it is contiguous.
fn numpy_to_tensor(name: &str, array: &Bound<'_, PyAny>) -> PyResult<Tensor> {
    fn take<T: numpy::Element + Copy>(a: &PyReadonlyArrayDyn<'_, T>) -> Vec<T> {
        match a.as_slice() {
            Ok(slice) => slice.to_vec(),
            Err(_) => a.as_array().iter().copied().collect(),
        }
    }
    if let Ok(a) = array.extract::<PyReadonlyArrayDyn<'_, f32>>() {
        return Ok(Tensor { shape: a.shape().to_vec(), values: Values::F32(take(&a)) });
    }
    if let Ok(a) = array.extract::<PyReadonlyArrayDyn<'_, i64>>() {
        return Ok(Tensor { shape: a.shape().to_vec(), values: Values::I64(take(&a)) });
    }
    if let Ok(a) = array.extract::<PyReadonlyArrayDyn<'_, u8>>() {
        return Ok(Tensor { shape: a.shape().to_vec(), values: Values::U8(take(&a)) });
    }
    if let Ok(a) = array.extract::<PyReadonlyArrayDyn<'_, bool>>() {
        return Ok(Tensor { shape: a.shape().to_vec(), values: Values::Bool(take(&a)) });
    }
    let dtype = array.getattr("dtype").map_or_else(|_| array.get_type().to_string(), |d| d.to_string());
    Err(FrameError::new_err(format!("tensor `{name}` is {dtype}; a frame holds float32, int64, uint8 or bool arrays")))
}

/// A dict of numpy arrays as the frame writer's named tensors.
fn named_tensors(tensors: &Bound<'_, PyDict>) -> PyResult<BTreeMap<String, Tensor>> {
    let mut named = BTreeMap::new();
    for (name, array) in tensors.iter() {
        let name: String = name.extract()?;
        let tensor = numpy_to_tensor(&name, &array)?;
        named.insert(name, tensor);
    }
    Ok(named)
}

/// Writes a frame file from named arrays and string metadata, checked as the
/// reader checks it before anything is written.
#[pyfunction]
fn write_frame_tensors(
    py: Python<'_>,
    path: PathBuf,
    tensors: &Bound<'_, PyDict>,
    metadata: BTreeMap<String, String>,
) -> PyResult<PyFrame> {
    let named = named_tensors(tensors)?;
    // Where the file cannot go is Python's OSError (the module's promise),
    // as for a head or frame that is not there.
    if path.is_dir() {
        return Err(PyIsADirectoryError::new_err(format!("frame path {} is a directory, not a frame file", path.display())));
    }
    let folder = path.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(folder) = folder.filter(|f| !f.is_dir()) {
        return Err(PyFileNotFoundError::new_err(format!("folder {} does not exist (frame {})", folder.display(), path.display())));
    }
    let frame = py.detach(|| write_frame_file(&path, &named, &metadata, &FrameLimits::default())).map_err(|e| {
        let unwritable = e.problems.iter().all(|p| matches!(p, Problem::Unwritable(_)));
        if unwritable { PyOSError::new_err(e.to_string()) } else { FrameError::new_err(e.to_string()) }
    })?;
    Ok(PyFrame { frame, in_memory: false })
}

/// A frame from named arrays and string metadata, in memory (no file),
/// checked as the reader checks a file: what a closed loop audits each tick.
#[pyfunction]
fn make_frame_tensors(py: Python<'_>, tensors: &Bound<'_, PyDict>, metadata: BTreeMap<String, String>) -> PyResult<PyFrame> {
    let named = named_tensors(tensors)?;
    let label = PathBuf::from(metadata.get("frame_id").map_or("<in-memory frame>", String::as_str));
    let frame = py
        .detach(|| frame_in_memory(&label, &named, &metadata, &FrameLimits::default()))
        .map_err(|e| FrameError::new_err(e.to_string()))?;
    Ok(PyFrame { frame, in_memory: true })
}

// ---------------------------------------------------------------- the head

fn engine_settings(device: &str, intra_threads: usize, ort_lib: Option<PathBuf>) -> PyResult<EngineSettings> {
    let device = Device::parse(device).map_err(|e| PyValueError::new_err(e.to_string()))?;
    EngineSettings::check_intra_threads(intra_threads, "intra_threads").map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(EngineSettings { ort_library: ort_lib, intra_threads, device })
}

/// A planning head loaded through ONNX Runtime and checked against the
/// contract.
#[pyclass(module = "cadet._cadet", frozen)]
struct PyHead {
    planner: OnnxPlanner,
    engine: EngineSettings,
    bytes: u64,
}

fn load_head(path: &std::path::Path, engine: &EngineSettings) -> PyResult<OnnxPlanner> {
    OnnxPlanner::load(path, engine).map_err(|e| match e {
        LoadError::Runtime(_) => PyRuntimeError::new_err(format!("{e:#}")),
        LoadError::Model(_) => ContractError::new_err(format!("{e:#}")),
    })
}

#[pymethods]
impl PyHead {
    #[new]
    #[pyo3(signature = (path, device = "cpu", intra_threads = 1, ort_lib = None))]
    fn new(py: Python<'_>, path: PathBuf, device: &str, intra_threads: usize, ort_lib: Option<PathBuf>) -> PyResult<Self> {
        let engine = engine_settings(device, intra_threads, ort_lib)?;
        existing_file(&path, "head", "an ONNX file")?;
        let bytes = std::fs::metadata(&path).map_or(0, |m| m.len());
        let planner = py.detach(|| load_head(&path, &engine))?;
        Ok(Self { planner, engine, bytes })
    }
    #[getter]
    fn path(&self) -> String {
        self.planner.path.display().to_string()
    }
    /// The contract as `GET /api/models` describes a model, as JSON.
    fn contract_json(&self) -> PyResult<String> {
        let c = &self.planner.contract;
        let name = self.planner.path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let info = ModelInfo {
            name,
            inputs: c.inputs.clone(),
            outputs: c.outputs.clone(),
            plan_format: c.plan_format,
            plan_is_delta: c.plan_is_delta,
            agents: c.fixed_agents,
            query_dim: self.planner.query_dim(),
            bytes: self.bytes,
        };
        serde_json::to_string(&info).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }
    /// The head's plan of `frame` with the agents in `removed` dropped
    /// (key-padding mask), as `[T, 2]` metres.
    #[pyo3(signature = (frame, removed = None))]
    fn plan<'py>(&self, py: Python<'py>, frame: &PyFrame, removed: Option<Vec<usize>>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let n = frame.frame.agents.len();
        let removed = removed.unwrap_or_default();
        if let Some(bad) = removed.iter().find(|&&i| i >= n) {
            return Err(PyValueError::new_err(format!("removed agent {bad} is out of range: the frame has {n} agents")));
        }
        self.planner.check_frame(&frame.frame).map_err(ContractError::new_err)?;
        let mut batch = RemovalBatch::new(n);
        batch.push_with(Fill::Drop, |j| removed.contains(&j));
        let plans = py.detach(|| self.planner.plan_batch(&frame.frame, &batch)).map_err(|e| ContractError::new_err(e.to_string()))?;
        plan_to_numpy(py, plans.plan(0))
    }
    fn __repr__(&self) -> String {
        format!(
            "Head({:?}, agents={}, query_dim={})",
            self.planner.path.display().to_string(),
            // A head without a fixed agent count takes any.
            self.planner.contract.fixed_agents.map_or_else(|| "any".to_owned(), |n| n.to_string()),
            self.planner.query_dim()
        )
    }
}

// ---------------------------------------------------------------- the audit

/// A plan as a `[T, 2]` numpy array of metres.
fn plan_to_numpy<'py>(py: Python<'py>, plan: &[[f64; 2]]) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let flat: Vec<f64> = plan.iter().flat_map(|p| [p[0], p[1]]).collect();
    PyArray1::from_vec(py, flat).reshape(vec![plan.len(), 2])
}

fn run_params(params_json: &str) -> PyResult<RunParams> {
    RunParams::from_request(Some(params_json)).map_err(|e| match e {
        cadet_api::ParamsError::Param(e) => param_error(e),
        other => PyValueError::new_err(other.to_string()),
    })
}

/// A parameter's error, named as Python's keyword arguments are (`lambda`
/// is a keyword there).
fn param_error(e: ParamError) -> PyErr {
    PyValueError::new_err(e.named_as("lambda", "lambda_").to_string())
}

/// An audit of a set of frame files, as `cadet audit` runs it.
#[pyclass(module = "cadet._cadet", frozen)]
struct PyAuditRun {
    outcome: AuditOutcome,
    params: AuditParams,
}

#[pymethods]
impl PyAuditRun {
    /// The records as one JSON array, in input order (one parse on the
    /// Python side, not one per record).
    fn records_json(&self, py: Python<'_>) -> PyResult<String> {
        py.detach(|| serde_json::to_string(&self.outcome.records)).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }
    /// summary.json.
    fn summary_json(&self) -> PyResult<String> {
        serde_json::to_string_pretty(&self.outcome.summary).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }
    /// The frames that could not be audited: (path, reason).
    fn rejected(&self) -> Vec<(String, String)> {
        self.outcome.summary.frames_not_audited.iter().map(|r| (r.file.clone(), r.reason.clone())).collect()
    }
    /// `cadet audit --out DIR`'s files.
    fn write(&self, py: Python<'_>, out_dir: PathBuf) -> PyResult<()> {
        py.detach(|| write_out(&out_dir, &self.outcome, &self.params)).map_err(|e| PyOSError::new_err(format!("{e:#}")))
    }
}

/// The two-stage audit of frame files or folders of them.
#[pyfunction]
#[pyo3(signature = (head, frames, params_json, workers = None, progress = false))]
fn audit(
    py: Python<'_>,
    head: &PyHead,
    frames: Vec<PathBuf>,
    params_json: &str,
    workers: Option<usize>,
    progress: bool,
) -> PyResult<PyAuditRun> {
    let run = run_params(params_json)?;
    if workers == Some(0) {
        return Err(PyValueError::new_err("workers must be at least 1"));
    }
    let workers = workers.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get));
    let settings =
        AuditSettings { model: head.planner.path.clone(), frames, out: None, run, engine: head.engine.clone(), workers, quiet: !progress };
    let outcome = py.detach(|| run_keeping(&settings, true)).map_err(|e| {
        // The audit's own words when the frames are the problem (no files,
        // or none that could be audited, each with its reasons).
        let text = format!("{e:#}");
        if e.is::<FramesError>() { FrameError::new_err(text) } else { PyRuntimeError::new_err(text) }
    })?;
    Ok(PyAuditRun { outcome, params: run.params() })
}

/// The online audit of one frame at a time with a fixed sigma per class
/// (and, for mean and prototype removal, substitutes fitted on calibration
/// frames).
#[pyclass(module = "cadet._cadet", frozen)]
struct PyAuditor {
    online: OnlineAudit,
}

#[pymethods]
impl PyAuditor {
    #[new]
    #[pyo3(signature = (head, params_json, sigma_by_class, calibration = None))]
    fn new(
        py: Python<'_>,
        head: &PyHead,
        params_json: &str,
        sigma_by_class: HashMap<String, f64>,
        calibration: Option<Vec<PathBuf>>,
    ) -> PyResult<Self> {
        let run = run_params(params_json)?;
        let path = head.planner.path.clone();
        let engine = head.engine.clone();
        let online = py.detach(|| -> PyResult<OnlineAudit> {
            let planner = load_head(&path, &engine)?;
            OnlineAudit::new(planner, run, sigma_by_class, calibration.as_deref()).map_err(|e| match e {
                OnlineError::NeedsCalibration(_) => {
                    PyValueError::new_err(format!("{e}: pass calibration=, the frame files or folders to fit it on"))
                }
                OnlineError::Sigma { .. } | OnlineError::CalibrationUnused(_) => PyValueError::new_err(e.to_string()),
                OnlineError::Calibration(_) => FrameError::new_err(format!("{e:#}")),
            })
        })?;
        Ok(Self { online })
    }
    /// The frame's audit record (an audit.jsonl line) as JSON.
    fn audit_json(&self, py: Python<'_>, frame: &PyFrame) -> PyResult<String> {
        serde_json::to_string(&self.record(py, frame)?).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }
    /// The PCR-TCM plan of the frame, `[T, 2]` metres.
    fn tcm_plan<'py>(&self, py: Python<'py>, frame: &PyFrame) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        plan_to_numpy(py, &self.record(py, frame)?.plan_tcm)
    }
    /// What the substitutes were fitted on, as JSON (`null` for mask and zero).
    fn calibration_json(&self) -> PyResult<String> {
        let info =
            self.online.calibration().map(|c| serde_json::json!({ "frames": c.frames, "queries": c.queries, "dictionary": c.dictionary }));
        serde_json::to_string(&info).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }
}

impl PyAuditor {
    /// The frame audited on its own, the GIL released.
    fn record(&self, py: Python<'_>, frame: &PyFrame) -> PyResult<FrameRecord> {
        py.detach(|| self.online.audit(&frame.frame)).map_err(ContractError::new_err)
    }
}

// ---------------------------------------------------------------- SpurGen and the bench

/// SpurGen's scenes as JSON (what the generator holds: the ego, perceived
/// agents, construction truth).
#[pyfunction]
fn spurgen_scenes_json(py: Python<'_>, seed: u64, count: usize, noise: f64) -> PyResult<String> {
    let config = SpurGenConfig::new(count, seed, noise).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let scenes = py.detach(|| generate(&config));
    serde_json::to_string(&scenes).map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

/// `cadet bench --format json` (less `timing`) for the given settings.
#[pyfunction]
#[allow(clippy::too_many_arguments, reason = "the flags of cadet bench, one argument each")]
fn bench_json(
    py: Python<'_>,
    seeds: usize,
    seed_base: u64,
    scenes: usize,
    theta: f64,
    rho_lo: f64,
    rho_hi: f64,
    lambda_: f64,
    removal: &str,
    stability: &str,
    reach: &str,
    min_influence_m: Option<f64>,
) -> PyResult<String> {
    let mut params = AuditParams::new(theta, rho_lo, rho_hi, lambda_).map_err(param_error)?;
    if let Some(floor_m) = min_influence_m {
        params = params.with_min_influence_m(floor_m).map_err(param_error)?;
    }
    let reach = Reach::parse(reach).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let removal = RemovalOperator::parse(removal).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let stability = StabilityMode::parse(stability, &StabilityMode::ALL).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let config = BenchConfig::new(seeds, seed_base, scenes, params, removal)
        .map_err(|e| PyValueError::new_err(e.to_string()))?
        .with_stability(stability)
        .with_reach(reach);
    let report = py.detach(|| bench_report(&config)).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    serde_json::to_string(&report).map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

// ---------------------------------------------------------------- the physics prior

/// The physics prior's corridor look-ahead (m) and T_max (s) for an ego
/// moving forward at `ego_forward_mps`, under `reach` with the engine's
/// other defaults: `PhysicsConfig::reach_at`, so a diagnostic in Python
/// never keeps its own copy of the formula.
#[pyfunction]
fn prior_reach(ego_forward_mps: f64, reach: &str) -> PyResult<(f64, f64)> {
    if !ego_forward_mps.is_finite() {
        return Err(PyValueError::new_err(format!("ego_forward_mps must be a finite speed in m/s, not {ego_forward_mps}")));
    }
    let reach = Reach::parse(reach).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(PhysicsConfig { reach, ..PhysicsConfig::default() }.reach_at(ego_forward_mps))
}

#[pymodule]
fn _cadet(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("CadetError", py.get_type::<CadetError>())?;
    m.add("FrameError", py.get_type::<FrameError>())?;
    m.add("ContractError", py.get_type::<ContractError>())?;
    m.add_class::<PyFrame>()?;
    m.add_class::<PyHead>()?;
    m.add_class::<PyAuditRun>()?;
    m.add_class::<PyAuditor>()?;
    m.add_function(wrap_pyfunction!(read_frame, m)?)?;
    m.add_function(wrap_pyfunction!(make_frame_tensors, m)?)?;
    m.add_function(wrap_pyfunction!(write_frame_tensors, m)?)?;
    m.add_function(wrap_pyfunction!(audit, m)?)?;
    m.add_function(wrap_pyfunction!(spurgen_scenes_json, m)?)?;
    m.add_function(wrap_pyfunction!(bench_json, m)?)?;
    m.add_function(wrap_pyfunction!(prior_reach, m)?)?;
    Ok(())
}
