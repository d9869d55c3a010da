//! The "Audit a planner" page's state, apart from the browser: the
//! parameter form and its validation, a run as its event stream builds it
//! (progress of both phases, frame records, per-frame rows, errors, the
//! summary). Pure, so it is tested natively (`tests/audit_native.rs`); the
//! server computes every number, the report crate lays out the tables, this
//! module only keeps the run.

use cadet_api::{ErrorCode, Event, EventLine, Phase, Progress, RunInfo, RunParams, RunStatus, StreamError};
use cadet_core::method::correction::PlanCorrection;
use cadet_core::method::physics::Reach;
use cadet_core::method::stability::StabilityMode;
use cadet_core::method::tcm::RemovalOperator;
use cadet_core::record::{FrameRecord, Summary};
use cadet_core::{AuditParams, MinScore};

/// The parameters of a new audit as the form holds them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AuditForm {
    pub theta: f64,
    pub rho_lo: f64,
    pub rho_hi: f64,
    pub lambda: f64,
    /// Agents with a lower detection score are not audited.
    pub min_score: f64,
    /// One of [`RemovalOperator::ALL`].
    pub removal: RemovalOperator,
    /// One of [`StabilityMode::REAL_FRAMES`].
    pub stability: StabilityMode,
    /// The internal-effect diagnostic (one more planner call where PCR flags).
    pub internal: bool,
    /// Smaller raw plan changes (m) are not scored.
    pub min_influence_m: f64,
    /// The physics prior's reach.
    pub reach: Reach,
}

impl Default for AuditForm {
    fn default() -> Self {
        let run = RunParams::default();
        let p = run.params();
        Self {
            theta: p.theta(),
            rho_lo: p.rho_lo(),
            rho_hi: p.rho_hi(),
            lambda: p.lambda(),
            min_score: run.min_score().value(),
            removal: run.removal(),
            stability: run.stability(),
            internal: run.internal(),
            min_influence_m: p.min_influence_m(),
            reach: run.reach(),
        }
    }
}

impl AuditForm {
    /// The `params` field of `POST /api/audits`, or why the values are
    /// refused (the core's own rule, in its words).
    pub fn params_json(&self) -> Result<String, String> {
        let params = AuditParams::new(self.theta, self.rho_lo, self.rho_hi, self.lambda)
            .and_then(|p| p.with_min_influence_m(self.min_influence_m))
            .map_err(|e| e.to_string())?;
        let min_score = MinScore::new(self.min_score).map_err(|e| e.to_string())?;
        let run = RunParams::new(params, min_score, self.removal, self.stability, self.internal)
            .map_err(|e| e.to_string())?
            .with_reach(self.reach);
        serde_json::to_string(&run).map_err(|e| e.to_string())
    }

    /// Every field the core refuses, each rule asked on its own (the
    /// constructors stop at the first): the form marks them all, not only
    /// the first. The others take their defaults for the question, and each
    /// of the gate's pair is asked against the widest partner (rho_lo
    /// against rho_hi 1, rho_hi against rho_lo 0), their order apart.
    pub fn invalid_fields(&self) -> Vec<&'static str> {
        let d = AuditParams::default();
        let rho_lo_alone = AuditParams::new(d.theta(), self.rho_lo, 1.0, d.lambda()).err();
        let rho_hi_alone = AuditParams::new(d.theta(), 0.0, self.rho_hi, d.lambda()).err();
        let order = (rho_lo_alone.is_none() && rho_hi_alone.is_none())
            .then(|| AuditParams::new(d.theta(), self.rho_lo, self.rho_hi, d.lambda()).err())
            .flatten();
        let refusals = [
            AuditParams::new(self.theta, d.rho_lo(), d.rho_hi(), d.lambda()).err(),
            rho_lo_alone,
            rho_hi_alone,
            order,
            AuditParams::new(d.theta(), d.rho_lo(), d.rho_hi(), self.lambda).err(),
            d.with_min_influence_m(self.min_influence_m).err(),
            MinScore::new(self.min_score).err(),
        ];
        let mut fields: Vec<&'static str> = Vec::new();
        for name in refusals.iter().flatten().flat_map(cadet_core::ParamError::names) {
            if !fields.contains(&name) {
                fields.push(name);
            }
        }
        fields
    }
}

/// Files a folder or a drop may hold that are frames.
pub fn is_frame_file(name: &str) -> bool {
    std::path::Path::new(name).extension().is_some_and(|e| e.eq_ignore_ascii_case("safetensors"))
}

/// One row of the per-frame table.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRow {
    /// Position in the stream (the order the server audited the frames in).
    pub index: usize,
    pub frame_id: String,
    pub environment: String,
    pub agents: usize,
    pub pcr_flags: usize,
    pub influence_flags: usize,
    pub protected: usize,
    pub correction_m: f64,
}

impl FrameRow {
    pub fn of(index: usize, r: &FrameRecord) -> Self {
        Self {
            index,
            frame_id: r.frame_id.clone(),
            environment: r.environment.clone(),
            agents: r.n_agents,
            pcr_flags: r.agents.iter().filter(|a| a.flagged).count(),
            influence_flags: r.agents.iter().filter(|a| a.flagged_influence_only).count(),
            protected: r.agents.iter().filter(|a| a.protected).count(),
            correction_m: PlanCorrection::between(&r.plan_base, &r.plan_tcm).final_displacement_m,
        }
    }
}

/// A run on the page: what its stream has delivered so far.
#[derive(Debug, Clone, PartialEq)]
pub struct RunView {
    pub id: String,
    pub model: String,
    pub params: Option<RunParams>,
    /// Number of uploaded frame files, when known.
    pub files: Option<usize>,
    pub status: RunStatus,
    /// `(done, total)` of each phase, once it has started (the dictionary:
    /// prototype removal only).
    pub ablation: Option<(usize, usize)>,
    pub dictionary: Option<(usize, usize)>,
    pub masking: Option<(usize, usize)>,
    pub frames: Vec<FrameRecord>,
    pub rows: Vec<FrameRow>,
    /// Frame failures and the fatal error, in arrival order.
    pub errors: Vec<StreamError>,
    pub summary: Option<Summary>,
    /// Events that could not be read (the stream goes on without them).
    pub unreadable: Vec<String>,
    /// The last stored event's id: a reconnect resumes after it.
    pub last_id: u64,
    /// The stream has said all it will (summary, or a fatal error).
    pub ended: bool,
}

impl RunView {
    /// A run known only by its id (just started, or opened from the URL).
    pub fn new(id: &str) -> Self {
        Self {
            id: id.to_string(),
            model: String::new(),
            params: None,
            files: None,
            status: RunStatus::Queued,
            ablation: None,
            dictionary: None,
            masking: None,
            frames: Vec::new(),
            rows: Vec::new(),
            errors: Vec::new(),
            summary: None,
            unreadable: Vec::new(),
            last_id: 0,
            ended: false,
        }
    }

    /// A run from the history, before its stream is read.
    pub fn from_info(info: &RunInfo) -> Self {
        let mut v = Self::new(&info.id);
        v.describe(info);
        v
    }

    /// What the run is (model, parameters, files), from its stored
    /// description; its status stays what the stream says.
    pub fn learn(&mut self, info: &RunInfo) {
        self.model.clone_from(&info.model);
        self.params = Some(info.params);
        self.files = Some(info.frames);
    }

    /// Takes the server's description (model, parameters, status).
    pub fn describe(&mut self, info: &RunInfo) {
        self.learn(info);
        // The stream knows better once it has ended (a notice such as
        // `interrupted` is not in the stored run yet when it is sent).
        if !self.ended || info.status.is_final() {
            self.status = info.status;
        }
    }

    /// Applies one event. Stored events at or before `last_id` (sent again
    /// after a reconnect) are skipped.
    pub fn apply(&mut self, line: EventLine) {
        if let Some(id) = line.id {
            if id <= self.last_id {
                return;
            }
            self.last_id = id;
        }
        match line.event {
            Event::Progress(Progress { phase, done, total }) => {
                // Progress after an `interrupted` notice is the run resumed:
                // it is running again, not still interrupted.
                if matches!(self.status, RunStatus::Queued | RunStatus::Interrupted) {
                    self.status = RunStatus::Running;
                    self.ended = false;
                }
                match phase {
                    Phase::Ablation => self.ablation = Some((done, total)),
                    Phase::Dictionary => self.dictionary = Some((done, total)),
                    Phase::Masking => self.masking = Some((done, total)),
                }
            }
            Event::Frame(record) => {
                self.rows.push(FrameRow::of(self.frames.len(), &record));
                self.frames.push(*record);
            }
            Event::Error(e) => {
                if e.fatal {
                    self.ended = true;
                    self.status = match e.code {
                        ErrorCode::Interrupted => RunStatus::Interrupted,
                        ErrorCode::Deleted => RunStatus::Unknown,
                        _ => RunStatus::Failed,
                    };
                }
                self.errors.push(e);
            }
            Event::Summary(s) => {
                self.summary = Some(*s);
                self.status = RunStatus::Done;
                self.ended = true;
            }
            Event::Other(_) => {}
        }
    }

    /// Whether the run has a dictionary phase: prototype removal (known
    /// from its parameters before the phase starts, so the fraction done
    /// never steps back when it does).
    pub fn has_dictionary(&self) -> bool {
        self.dictionary.is_some() || self.params.as_ref().is_some_and(|p| p.removal() == RemovalOperator::Prototype)
    }

    /// Fraction of the run's phases done, each counted alike, in [0, 1].
    pub fn fraction(&self) -> f64 {
        let part = |p: Option<(usize, usize)>| p.map_or(0.0, |(d, t)| if t == 0 { 1.0 } else { (d as f64 / t as f64).min(1.0) });
        if self.status == RunStatus::Done {
            return 1.0;
        }
        if self.has_dictionary() {
            (part(self.ablation) + part(self.dictionary) + part(self.masking)) / 3.0
        } else {
            0.5 * (part(self.ablation) + part(self.masking))
        }
    }
}

/// The run's parameters as the core's (the summary's tables name the
/// gate's thresholds); the defaults when the run has none (yet).
/// The audit page's notice for the keys of its URL query it does not read
/// (it reads `page` and `run`; the workbench's settings are not its), or
/// `None` when there are none.
pub fn unknown_query_keys(query: &str) -> Option<String> {
    let mut unknown: Vec<&str> = Vec::new();
    for pair in query.trim_start_matches('?').split('&').filter(|p| !p.is_empty()) {
        let key = pair.split_once('=').map_or(pair, |(k, _)| k);
        if !matches!(key, "page" | "run") && !unknown.contains(&key) {
            unknown.push(key);
        }
    }
    (!unknown.is_empty()).then(|| {
        let shown: Vec<String> = unknown.iter().take(5).map(|k| format!("`{}`", k.chars().take(40).collect::<String>())).collect();
        format!("Ignored in the address: {} (this page reads page= and run=; the audit's settings are in the form).", shown.join(", "))
    })
}

pub fn run_params(params: Option<&RunParams>) -> AuditParams {
    params.map(RunParams::params).unwrap_or_default()
}

/// What a screen reader hears of a run's progress: a phase starting or
/// ending and the run's end, not every frame (a 10,000-frame run streams
/// 20,000 progress events).
pub fn progress_words(
    status: RunStatus,
    ablation: Option<(usize, usize)>,
    dictionary: Option<(usize, usize)>,
    masking: Option<(usize, usize)>,
) -> String {
    let running = |p: Option<(usize, usize)>| p.is_some_and(|(done, total)| done < total);
    match status {
        RunStatus::Done => String::from("Run done."),
        RunStatus::Failed | RunStatus::Interrupted => format!("Run {}.", status.name()),
        _ if running(masking) => String::from("Ablation done; masking running."),
        _ if masking.is_some() => String::from("Masking done."),
        _ if dictionary.is_some() => String::from("Ablation done; dictionary running."),
        _ if running(ablation) => String::from("Ablation running."),
        _ => String::new(),
    }
}

/// Rows a Page Up or Page Down moves in a keyboard-driven list.
pub const PAGE_ROWS: usize = 10;

/// Where a key moves the current row of a list of `len` rows that the
/// keyboard walks as one tab stop (the frame table): arrows one row, Page
/// Up / Page Down [`PAGE_ROWS`], Home / End the ends, clamped to the list.
/// `None` for any other key, or an empty list, so the key does what it
/// always does.
pub fn list_key_target(key: &str, at: usize, len: usize) -> Option<usize> {
    let last = len.checked_sub(1)?;
    let at = at.min(last);
    let to = match key {
        "ArrowDown" => at.saturating_add(1),
        "ArrowUp" => at.saturating_sub(1),
        "PageDown" => at.saturating_add(PAGE_ROWS),
        "PageUp" => at.saturating_sub(PAGE_ROWS),
        "Home" => 0,
        "End" => last,
        _ => return None,
    };
    Some(to.min(last))
}

/// The Start button while the files go out: the share sent and of how
/// much, once the browser reports it; once every byte is out, that the
/// server has yet to answer (it checks the frames as they arrive, so its
/// answer can take a while behind a slow link).
pub fn upload_words(sent: Option<(f64, f64)>) -> String {
    match sent {
        Some((done, total)) if total > 0.0 && done >= total => format!("uploaded {}; waiting for the server…", human_bytes(total)),
        Some((done, total)) if total > 0.0 => {
            format!("uploading… {:.0}% of {}", (100.0 * done / total).clamp(0.0, 100.0).floor(), human_bytes(total))
        }
        _ => String::from("uploading…"),
    }
}

/// A byte count for people.
pub fn human_bytes(bytes: f64) -> String {
    if bytes >= 1e6 {
        format!("{:.1} MB", bytes / 1e6)
    } else if bytes >= 1e3 {
        format!("{:.1} kB", bytes / 1e3)
    } else {
        format!("{bytes:.0} B")
    }
}

/// A tensor shape as `[1, N, 16]` (dynamic axes by their role: B for the
/// first, N otherwise).
pub fn shape_text(shape: &[i64]) -> String {
    let dims: Vec<String> = shape
        .iter()
        .enumerate()
        .map(|(k, &d)| {
            if d >= 0 {
                d.to_string()
            } else if k == 0 {
                String::from("B")
            } else {
                String::from("N")
            }
        })
        .collect();
    format!("[{}]", dims.join(", "))
}

/// The text of an SVG document's first `<text>` element (the server's
/// figures open with their title), unescaped; the figure's alt text.
pub fn svg_title(svg: &str) -> Option<String> {
    let start = svg.find("<text")?;
    let open_end = start + svg[start..].find('>')? + 1;
    let close = open_end + svg[open_end..].find("</text>")?;
    let raw = svg[open_end..close].trim();
    let text = raw.replace("&lt;", "<").replace("&gt;", ">").replace("&quot;", "\"").replace("&#39;", "'").replace("&amp;", "&");
    (!text.is_empty()).then_some(text)
}
