//! `cadet-api` is the audit server's HTTP contract (DESIGN.md section 2,
//! "Server API") as types: what `cadet serve` writes and the browser reads,
//! serialised and deserialised by the same definitions on both sides.
//!
//! | item | what |
//! |---|---|
//! | [`RunParams`] | a run's parameters: the `params` field of an upload, checked once |
//! | [`RunStatus`], [`RunInfo`], [`RunDetail`], [`FileInfo`], [`Accepted`] | runs as the API lists and shows them |
//! | [`ModelInfo`], [`Port`], [`PlanFormat`] | the heads `GET /api/models` offers, with their contract |
//! | [`Phase`], [`Progress`], [`StreamError`], [`EventKind`], [`EventLine`] | the event stream (SSE and NDJSON) |
//! | [`ErrorCode`], [`ErrorBody`] | every error a response or a stream can carry |
//!
//! A frame event's data is `cadet_core::record::FrameRecord` and a summary
//! event's `cadet_core::record::Summary`: the records of `cadet audit`.

use cadet_core::method::physics::{PhysicsParams, Reach};
use cadet_core::method::stability::{NotRealFrames, StabilityMode};
use cadet_core::method::tcm::RemovalOperator;
use cadet_core::params::{ParamError, UnknownName};
use cadet_core::record::{FrameRecord, Summary};
use cadet_core::{AuditParams, MinScore};
use serde::{Deserialize, Deserializer, Serialize};

// ---------------------------------------------------------------- parameters

/// The parameters of a run, checked: PCR's (validated by the core), the
/// minimum detection score of an audited agent, the removal operator and
/// whether the internal-effect diagnostic runs. Written as `{theta, rho_lo,
/// rho_hi, lambda, min_influence_m, min_score, removal, stability, reach,
/// internal}`, the removal by its audit name (`mask`, `zero`, `mean`,
/// `prototype`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RunParams {
    #[serde(flatten)]
    params: AuditParams,
    min_score: MinScore,
    #[serde(serialize_with = "cadet_core::method::tcm::by_audit_name::serialize")]
    removal: RemovalOperator,
    /// Sigma's estimate: `class` (the default) or `none` (the paper's
    /// single-frame protocol).
    stability: StabilityMode,
    /// The physics prior's reach: `closing` (the default), `speed` or `fixed`
    /// (60 m and 4 s at every speed).
    reach: Reach,
    internal: bool,
}

/// Why a `params` field was refused, in the words the client sees.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamsError {
    #[error(
        "{0} (expected JSON like {{\"theta\": 0.5, \"rho_lo\": 0.2, \"rho_hi\": 0.6, \"lambda\": 1.0, \"min_influence_m\": 1.0, \"min_score\": 0.25, \"removal\": \"mask\", \"stability\": \"class\", \"reach\": \"closing\", \"internal\": true}})"
    )]
    Json(String),
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error(transparent)]
    NotRealFrames(#[from] NotRealFrames),
    #[error(transparent)]
    UnknownName(#[from] UnknownName),
}

/// `params` as a client sends it: every key optional.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ParamsRequest {
    theta: Option<f64>,
    rho_lo: Option<f64>,
    rho_hi: Option<f64>,
    lambda: Option<f64>,
    min_influence_m: Option<f64>,
    min_score: Option<f64>,
    removal: Option<String>,
    stability: Option<String>,
    reach: Option<String>,
    internal: Option<bool>,
}

/// What a request's absent keys mean: today's defaults for a new upload;
/// for a stored run, what runs did before the key existed, so resuming it
/// gives the same numbers.
#[derive(Debug, Clone, Copy)]
struct Absent {
    min_score: MinScore,
    min_influence_m: f64,
    reach: Reach,
}

impl Absent {
    const NEW: Self =
        Self { min_score: MinScore::REAL_FRAMES, min_influence_m: cadet_core::params::DEFAULT_MIN_INFLUENCE_M, reach: Reach::Closing };
    /// Before `min_score`: every agent audited; before `min_influence_m`
    /// and `reach`: no floor and the fixed reach.
    const STORED: Self = Self { min_score: MinScore::ALL, min_influence_m: 0.0, reach: Reach::Fixed };
}

impl Default for RunParams {
    /// `cadet audit`'s defaults: the paper's PCR parameters and real-frame
    /// minimum score (0.25), mask removal, class-level sigma, the
    /// internal-effect diagnostic on.
    fn default() -> Self {
        Self {
            params: AuditParams::default(),
            min_score: MinScore::REAL_FRAMES,
            removal: RemovalOperator::Null,
            stability: StabilityMode::Class,
            reach: Reach::default(),
            internal: true,
        }
    }
}

impl RunParams {
    /// Validated parameters (the core's rules, the sigma modes of real
    /// frames).
    pub fn new(
        params: AuditParams,
        min_score: MinScore,
        removal: RemovalOperator,
        stability: StabilityMode,
        internal: bool,
    ) -> Result<Self, ParamsError> {
        Ok(Self { params, min_score, removal, stability: stability.check_real_frames()?, reach: Reach::default(), internal })
    }

    /// The same parameters with the prior's reach.
    #[must_use]
    pub fn with_reach(self, reach: Reach) -> Self {
        Self { reach, ..self }
    }

    /// PCR's parameters and the minimum raw influence.
    pub fn params(&self) -> AuditParams {
        self.params
    }

    pub fn min_score(&self) -> MinScore {
        self.min_score
    }

    /// The removal operator.
    pub fn removal(&self) -> RemovalOperator {
        self.removal
    }

    /// Sigma's estimate, one real frames offer.
    pub fn stability(&self) -> StabilityMode {
        self.stability
    }

    pub fn reach(&self) -> Reach {
        self.reach
    }

    /// Whether the internal-effect diagnostic runs.
    pub fn internal(&self) -> bool {
        self.internal
    }

    /// The physics prior of the run.
    pub fn physics(&self) -> PhysicsParams {
        PhysicsParams::default().with_reach(self.reach)
    }

    /// Parses and checks the `params` field of an upload (absent or blank:
    /// the defaults).
    pub fn from_request(text: Option<&str>) -> Result<Self, ParamsError> {
        let request: ParamsRequest = match text.map(str::trim).filter(|t| !t.is_empty()) {
            // An object only: serde would also take an array of the values
            // in field order, and name its struct when one is wrong.
            Some(t) if !t.starts_with('{') => {
                return Err(ParamsError::Json(format!(
                    "params are an object of named values, not `{}`",
                    t.chars().take(40).collect::<String>()
                )));
            }
            Some(t) => serde_json::from_str(t).map_err(|e| ParamsError::Json(e.to_string()))?,
            None => ParamsRequest::default(),
        };
        Self::check(&request, Absent::NEW)
    }

    /// The defaults for what `request` leaves out (those of `absent`), then
    /// every rule.
    fn check(request: &ParamsRequest, absent: Absent) -> Result<Self, ParamsError> {
        let d = AuditParams::default();
        let params = AuditParams::new(
            request.theta.unwrap_or(d.theta()),
            request.rho_lo.unwrap_or(d.rho_lo()),
            request.rho_hi.unwrap_or(d.rho_hi()),
            request.lambda.unwrap_or(d.lambda()),
        )?
        .with_min_influence_m(request.min_influence_m.unwrap_or(absent.min_influence_m))?;
        let name = request.removal.as_deref().unwrap_or("mask");
        let removal = RemovalOperator::parse_audit(name)?;
        let min_score = request.min_score.map_or(Ok(absent.min_score), MinScore::new)?;
        // Without `stability`: class-level sigma, what every run did before the field existed.
        let name = request.stability.as_deref().unwrap_or("class");
        let stability = StabilityMode::parse(name, &StabilityMode::REAL_FRAMES)?;
        let reach = match request.reach.as_deref() {
            None => absent.reach,
            Some(name) => Reach::parse(name)?,
        };
        Ok(Self::new(params, min_score, removal, stability, request.internal.unwrap_or(true))?.with_reach(reach))
    }
}

impl<'de> Deserialize<'de> for RunParams {
    /// A stored or served run's parameters, checked again on the way in.
    /// A key it lacks is a run's from before the key existed ([`Absent::STORED`]):
    /// resuming it must give the same numbers.
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        Self::check(&ParamsRequest::deserialize(deserializer)?, Absent::STORED).map_err(serde::de::Error::custom)
    }
}

// ---------------------------------------------------------------- runs

/// Where a run is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    Queued,
    Running,
    Done,
    Failed,
    /// The server stopped while the run was queued or running; resumable.
    Interrupted,
    /// A status this side does not know (a newer server); never sent.
    #[serde(other)]
    Unknown,
}

impl RunStatus {
    pub fn name(self) -> &'static str {
        match self {
            Self::Queued => "queued",
            Self::Running => "running",
            Self::Done => "done",
            Self::Failed => "failed",
            Self::Interrupted => "interrupted",
            Self::Unknown => "unknown",
        }
    }

    /// By name; `None` for a name this side does not know.
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::Queued, Self::Running, Self::Done, Self::Failed, Self::Interrupted].into_iter().find(|s| s.name() == name)
    }

    /// No more events will come (until a resume).
    pub fn is_final(self) -> bool {
        matches!(self, Self::Done | Self::Failed | Self::Interrupted)
    }
}

/// A run as `GET /api/audits` lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    pub id: String,
    pub status: RunStatus,
    pub model: String,
    pub params: RunParams,
    /// Number of frame files.
    pub frames: usize,
    pub created_ms: i64,
    pub updated_ms: i64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub summary: Option<Summary>,
    /// Events stored so far.
    pub events: u64,
}

/// An uploaded frame file of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileInfo {
    pub index: usize,
    /// The client's file name (for display and the frame id); never a path.
    pub name: String,
    pub bytes: u64,
}

/// `GET /api/audits/{id}`: the run, its frame files and its report files
/// (`summary.md`, the SVG figures). Read with [`RunDetail::from_json`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunDetail {
    #[serde(flatten)]
    pub run: RunInfo,
    pub files: Vec<FileInfo>,
    pub reports: Vec<String>,
}

impl RunDetail {
    /// Reads a run's detail from its JSON text.
    ///
    /// The text is read twice, as the run and for its files, as
    /// [`parse_event`] reads an event: a derived reader of the flattened run
    /// would buffer it first and compile the summary's deserializers a
    /// second time into the browser's wasm.
    pub fn from_json(text: &str) -> Result<Self, serde_json::Error> {
        #[derive(Deserialize)]
        struct Listing {
            files: Vec<FileInfo>,
            reports: Vec<String>,
        }
        let run: RunInfo = serde_json::from_str(text)?;
        let Listing { files, reports } = serde_json::from_str(text)?;
        Ok(Self { run, files, reports })
    }
}

/// `202` of `POST /api/audits`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Accepted {
    pub id: String,
    pub status: RunStatus,
    pub frames: usize,
    /// Where the run's events stream.
    pub events: String,
}

// ---------------------------------------------------------------- models

/// A declared tensor of a head.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Port {
    pub name: String,
    /// `f32`, `i64`, `bool`, `u8`, ...
    pub dtype: String,
    /// -1 for a dynamic dimension.
    pub shape: Vec<i64>,
}

/// How a head reports its plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanFormat {
    /// `plan` [B, T, 2].
    Plan,
    /// `plan_modes` [B, C, K, T, 2] + `plan_scores` [B, C, K].
    Modes,
}

/// One entry of `GET /api/models`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    pub name: String,
    pub inputs: Vec<Port>,
    pub outputs: Vec<Port>,
    pub plan_format: PlanFormat,
    pub plan_is_delta: bool,
    /// N, when the head fixes the agent count (else any N).
    pub agents: Option<usize>,
    /// D, the width of an agent query.
    pub query_dim: usize,
    pub bytes: u64,
}

// ---------------------------------------------------------------- events

/// The passes of a run over its frames, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Every frame under all its single-agent ablation masks (influence, rho, sigma).
    Ablation,
    /// Prototype removal only, between the two others: every audited frame
    /// read once more for the sample of agent queries the k-means
    /// dictionary is fitted on.
    Dictionary,
    /// Every frame under its TCM and probe masks; records come out here.
    Masking,
}

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Self::Ablation => "ablation",
            Self::Dictionary => "dictionary",
            Self::Masking => "masking",
        }
    }
}

/// A `progress` event; each phase starts at `done` 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Progress {
    pub phase: Phase,
    pub done: usize,
    pub total: usize,
}

/// An `error` event: one frame failed (`fatal: false`), or the run ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StreamError {
    pub code: ErrorCode,
    /// The frame's position in the upload, for `frame_failed`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<usize>,
    pub message: String,
    #[serde(default)]
    pub fatal: bool,
}

/// The kinds of event a stream carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventKind {
    Progress,
    Frame,
    Summary,
    Error,
}

impl EventKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Progress => "progress",
            Self::Frame => "frame",
            Self::Summary => "summary",
            Self::Error => "error",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        [Self::Progress, Self::Frame, Self::Summary, Self::Error].into_iter().find(|k| k.name() == name)
    }
}

/// One event of a run's stream.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    Progress(Progress),
    Frame(Box<FrameRecord>),
    Error(StreamError),
    Summary(Box<Summary>),
    /// A kind this side does not know; skipped.
    Other(String),
}

/// An event with its id (`None` for notices such as `interrupted`, which
/// are not part of the stored stream and do not move resumption).
#[derive(Debug, Clone, PartialEq)]
pub struct EventLine {
    pub id: Option<u64>,
    pub event: Event,
}

/// One NDJSON line of a stream: `{"type", "id", "data"}` (no `id` for a
/// notice), `data` being the event's JSON text as stored.
pub fn ndjson_line(kind: EventKind, id: Option<u64>, data_json: &str) -> String {
    match id {
        Some(id) => format!("{{\"type\":\"{}\",\"id\":{id},\"data\":{data_json}}}\n", kind.name()),
        None => format!("{{\"type\":\"{}\",\"data\":{data_json}}}\n", kind.name()),
    }
}

/// Reads one NDJSON line `{"type", "id", "data"}`.
///
/// The line is read twice, for its type and then as that type's record,
/// straight from the text: going through `serde_json::Value` would compile
/// every record's deserializer a second time into the browser's wasm.
pub fn parse_event(line: &str) -> Result<EventLine, String> {
    #[derive(Deserialize)]
    struct Kind {
        #[serde(rename = "type")]
        kind: String,
        #[serde(default)]
        id: Option<u64>,
    }
    #[derive(Deserialize)]
    struct Data<T> {
        data: T,
    }
    fn data<T: serde::de::DeserializeOwned>(line: &str, what: &str) -> Result<T, String> {
        serde_json::from_str::<Data<T>>(line).map(|d| d.data).map_err(|e| format!("an unreadable `{what}` event ({e})"))
    }
    let head: Kind = serde_json::from_str(line).map_err(|e| format!("an unreadable event ({e})"))?;
    let event = match EventKind::from_name(&head.kind) {
        Some(EventKind::Progress) => Event::Progress(data(line, "progress")?),
        Some(EventKind::Frame) => Event::Frame(Box::new(data(line, "frame")?)),
        Some(EventKind::Error) => Event::Error(data(line, "error")?),
        Some(EventKind::Summary) => Event::Summary(Box::new(data(line, "summary")?)),
        None => Event::Other(head.kind),
    };
    Ok(EventLine { id: head.id, event })
}

// ---------------------------------------------------------------- errors

/// Every error code a response (`{"error": {"code", "message"}}`) or a
/// stream's `error` event can carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    // Responses.
    NotFound,
    PayloadTooLarge,
    Busy,
    Internal,
    InvalidParams,
    InvalidModelName,
    UnknownModel,
    InvalidField,
    InvalidMultipart,
    UnknownField,
    MissingModel,
    NoFrames,
    InvalidFrame,
    FrameDoesNotFitModel,
    InvalidLastEventId,
    Timeout,
    Unauthorized,
    MethodNotAllowed,
    NotInterrupted,
    /// A resume whose head file changed since the run began (409).
    ModelChanged,
    /// A request that does not parse (a path, query or header), refused before it reached a route.
    BadRequest,
    UriTooLong,
    HeadersTooLarge,
    // Streams (and `internal`).
    FrameFailed,
    Interrupted,
    Deleted,
    ModelUnavailable,
    AuditFailed,
    /// A code this side does not know (a newer server); never sent.
    #[serde(other)]
    Unknown,
}

impl ErrorCode {
    /// The code as it is written.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::NotFound => "not_found",
            Self::PayloadTooLarge => "payload_too_large",
            Self::Busy => "busy",
            Self::Internal => "internal",
            Self::InvalidParams => "invalid_params",
            Self::InvalidModelName => "invalid_model_name",
            Self::UnknownModel => "unknown_model",
            Self::InvalidField => "invalid_field",
            Self::InvalidMultipart => "invalid_multipart",
            Self::UnknownField => "unknown_field",
            Self::MissingModel => "missing_model",
            Self::NoFrames => "no_frames",
            Self::InvalidFrame => "invalid_frame",
            Self::FrameDoesNotFitModel => "frame_does_not_fit_model",
            Self::InvalidLastEventId => "invalid_last_event_id",
            Self::Timeout => "timeout",
            Self::Unauthorized => "unauthorized",
            Self::MethodNotAllowed => "method_not_allowed",
            Self::NotInterrupted => "not_interrupted",
            Self::ModelChanged => "model_changed",
            Self::BadRequest => "bad_request",
            Self::UriTooLong => "uri_too_long",
            Self::HeadersTooLarge => "headers_too_large",
            Self::FrameFailed => "frame_failed",
            Self::Interrupted => "interrupted",
            Self::Deleted => "deleted",
            Self::ModelUnavailable => "model_unavailable",
            Self::AuditFailed => "audit_failed",
            Self::Unknown => "unknown",
        }
    }
}

/// The body of every error response.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorBody {
    pub error: ErrorDetail,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorDetail {
    pub code: ErrorCode,
    pub message: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn params_are_checked_and_written_canonically() {
        let p = RunParams::from_request(Some(r#"{"theta": 0.45, "removal": "null"}"#)).unwrap();
        assert_eq!(
            serde_json::to_string(&p).unwrap(),
            format!(
                r#"{{"theta":0.45,"rho_lo":0.2,"rho_hi":0.6,"lambda":1.0,"min_influence_m":{:?},"min_score":0.25,"removal":"mask","stability":"class","reach":"closing","internal":true}}"#,
                cadet_core::params::DEFAULT_MIN_INFLUENCE_M
            )
        );
        let back: RunParams = serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap();
        assert_eq!(back, p);
        assert_eq!(RunParams::from_request(None).unwrap(), RunParams::default());
        assert_eq!(RunParams::from_request(Some("  ")).unwrap(), RunParams::default());
    }

    #[test]
    fn bad_params_say_what_is_wrong() {
        let err = |t: &str| RunParams::from_request(Some(t)).unwrap_err().to_string();
        assert!(err(r#"{"theta": 2}"#).contains("theta must be a finite number in [0, 1]"));
        assert_eq!(RunParams::from_request(Some(r#"{"removal": "prototype"}"#)).unwrap().removal(), RemovalOperator::Prototype);
        assert_eq!(err(r#"{"removal": "blur"}"#), "removal `blur` is not one of mask, zero, mean, prototype");
        assert!(err(r#"{"colour": 1}"#).contains("unknown field `colour`") && err("{").contains("expected JSON like"));
        assert!(serde_json::from_str::<RunParams>(r#"{"theta": 5}"#).is_err(), "stored params are checked too");
        assert!(err(r#"{"min_score": 1.5}"#).contains("min_score must be a finite number in [0, 1]"));
        assert!(serde_json::from_str::<RunParams>(r#"{"min_score": -1}"#).is_err());
        assert!(err(r#"{"stability": "rerender"}"#).contains("real frames offer none and class"));
        assert_eq!(err(r#"{"stability": "often"}"#), "stability `often` is not one of none, class");
        // Only an object: serde alone took the values as an array in field order.
        for array in [r#"[0.9, 0.2, 0.6, 1, 1, 0.25, "mask", "class", "closing", true]"#, "[]", "0.5"] {
            let e = err(array);
            assert!(e.starts_with("params are an object of named values, not `") && !e.contains("ParamsRequest"), "{e}");
        }
    }

    #[test]
    fn stability_is_class_unless_asked_and_for_an_older_stored_run() {
        assert_eq!(RunParams::from_request(None).unwrap().stability, StabilityMode::Class);
        assert_eq!(RunParams::from_request(Some(r#"{"stability": "none"}"#)).unwrap().stability, StabilityMode::None);
        let stored: RunParams = serde_json::from_str(r#"{"theta":0.5,"removal":"mask","internal":true}"#).unwrap();
        assert_eq!(stored.stability, StabilityMode::Class);
    }

    #[test]
    fn min_score_defaults_to_the_papers_for_a_request_and_to_every_agent_for_an_older_stored_run() {
        assert_eq!(RunParams::from_request(None).unwrap().min_score, MinScore::REAL_FRAMES);
        assert_eq!(RunParams::from_request(Some(r#"{"min_score": 0}"#)).unwrap().min_score, MinScore::ALL);
        let stored: RunParams = serde_json::from_str(r#"{"theta":0.5,"removal":"mask","internal":true}"#).unwrap();
        assert_eq!(stored.min_score, MinScore::ALL, "a run stored before min_score existed audited every agent");
    }

    #[test]
    fn the_floor_and_the_reach_default_to_todays_for_a_request_and_to_the_papers_for_an_older_stored_run() {
        let new = RunParams::from_request(None).unwrap();
        assert_eq!((new.params.min_influence_m(), new.reach), (cadet_core::params::DEFAULT_MIN_INFLUENCE_M, Reach::Closing));
        let asked = RunParams::from_request(Some(r#"{"min_influence_m": 0.5, "reach": "fixed"}"#)).unwrap();
        assert_eq!((asked.params.min_influence_m(), asked.reach), (0.5, Reach::Fixed));
        assert_eq!(asked.physics(), PhysicsParams::fixed());
        let stored: RunParams = serde_json::from_str(r#"{"theta":0.5,"removal":"mask","internal":true}"#).unwrap();
        assert_eq!((stored.params.min_influence_m(), stored.reach), (0.0, Reach::Fixed), "a run stored before the keys existed");
        let err = |t: &str| RunParams::from_request(Some(t)).unwrap_err().to_string();
        assert_eq!(err(r#"{"reach": "far"}"#), "reach `far` is not one of closing, speed, fixed");
        assert!(err(r#"{"min_influence_m": -0.1}"#).contains("min_influence_m must be a finite number >= 0"));
    }

    #[test]
    fn a_run_detail_reads_back_what_the_server_writes() {
        let run = RunInfo {
            id: String::from("r1"),
            status: RunStatus::Done,
            model: String::from("head"),
            params: RunParams::default(),
            frames: 2,
            created_ms: 1,
            updated_ms: 2,
            error: Some(String::from("frame 1: bad")),
            summary: None,
            events: 3,
        };
        let files = vec![FileInfo { index: 0, name: String::from("a.safetensors"), bytes: 10 }];
        let detail = RunDetail { run, files, reports: vec![String::from("summary.md")] };
        let text = serde_json::to_string(&detail).unwrap();
        assert!(text.starts_with(r#"{"id":"r1","status":"done""#), "the run's keys at the top level: {text}");
        assert_eq!(RunDetail::from_json(&text).unwrap(), detail);
        let without_files = text.replace(r#""files""#, r#""file_list""#);
        assert!(RunDetail::from_json(&without_files).unwrap_err().to_string().contains("missing field `files`"));
        assert!(RunDetail::from_json(r#"{"files": [], "reports": []}"#).unwrap_err().to_string().contains("missing field `id`"));
    }

    #[test]
    fn codes_are_written_as_their_names() {
        for code in [ErrorCode::FrameDoesNotFitModel, ErrorCode::InvalidLastEventId, ErrorCode::Interrupted] {
            assert_eq!(serde_json::to_string(&code).unwrap(), format!("\"{}\"", code.as_str()));
        }
        assert_eq!(serde_json::from_str::<ErrorCode>("\"from_the_future\"").unwrap(), ErrorCode::Unknown);
        assert_eq!(serde_json::from_str::<RunStatus>("\"paused\"").unwrap(), RunStatus::Unknown);
        assert_eq!(RunStatus::from_name("interrupted"), Some(RunStatus::Interrupted));
    }

    #[test]
    fn a_frame_failure_lists_its_frame_before_the_message() {
        let e = StreamError { code: ErrorCode::FrameFailed, frame: Some(3), message: "bad".into(), fatal: false };
        assert_eq!(serde_json::to_string(&e).unwrap(), r#"{"code":"frame_failed","frame":3,"message":"bad","fatal":false}"#);
        let notice = StreamError { code: ErrorCode::Deleted, frame: None, message: "gone".into(), fatal: true };
        let line = ndjson_line(EventKind::Error, None, &serde_json::to_string(&notice).unwrap());
        assert_eq!(line, "{\"type\":\"error\",\"data\":{\"code\":\"deleted\",\"message\":\"gone\",\"fatal\":true}}\n");
        let back = parse_event(line.trim()).unwrap();
        assert_eq!(back, EventLine { id: None, event: Event::Error(notice) });
        let progress = ndjson_line(EventKind::Progress, Some(4), r#"{"phase":"masking","done":2,"total":3}"#);
        assert_eq!(
            parse_event(progress.trim()).unwrap(),
            EventLine { id: Some(4), event: Event::Progress(Progress { phase: Phase::Masking, done: 2, total: 3 }) }
        );
    }
}
