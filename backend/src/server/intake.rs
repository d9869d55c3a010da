//! Receiving an upload. The request task reads the multipart body and hands
//! each part to an intake thread, which checks every frame (file format,
//! limits, the chosen head's contract) and writes it under its generated
//! name while the next part arrives. When a job is free, the intake also
//! claims it and starts the run's ablation stage on the frames as they come
//! ([`EarlyAblation`]), so the upload and the audit overlap; the run takes
//! over those results and the claimed job when the upload is complete.
//!
//! The early stage only takes CPU the upload leaves idle: frames are offered
//! to it while the intake has spent more time waiting for parts than
//! working on them (the upload is bound by the network, not the CPU). When
//! client and server share a machine the upload is CPU-bound, and the early
//! stage would only slow it down.
//!
//! The first problem in the order of the body wins: a request that fails
//! asks the intake first whether an earlier part already failed. A frame
//! file that is refused does not stop the upload: the intake checks the
//! rest of the body too, so the refusal names every bad file at once (up to
//! [`MAX_REFUSED_FRAMES`], where it stops reading). A frame file with the
//! same bytes as an earlier one of the upload is refused as a copy: audited
//! twice it would count twice in sigma and the summary. Whatever
//! way an upload ends short of a run (a rejected part, a dropped
//! connection, a timeout), the intake removes what it wrote and gives back
//! the job and the sessions.

use std::collections::HashMap;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use cadet_api::RunParams;
use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc};

use super::error::ApiError;
use super::models::Model;
use super::runs::{EarlyStart, JobPermit, Runner};
use super::store::{Store, StoredFrame};
use crate::frames::source::read_bytes;
use crate::frames::{COPY_COUNTS_TWICE, Contents, Frame, FrameLimits, parse_frame};
use crate::runner::{Ablated, AuditJob, EarlyAblation};
use crate::settings::Limits;

/// Frame bytes received but not yet checked, at most (one larger frame
/// passes alone): the request reads ahead of the checks by this much.
const READ_AHEAD_BYTES: usize = 32 << 20;

/// Parts waiting for the intake, at most.
const READ_AHEAD_PARTS: usize = 64;

/// An early stage that gets no frame for this long gives its job back, so a
/// slow client does not hold a job others are queued for. Its results stay.
const EARLY_IDLE: Duration = Duration::from_secs(1);

/// Frames waiting for the early stage, at most (bytes of their files): a
/// link delivers frames in bursts, and a frame declined is one the run
/// ablates after the upload.
const EARLY_QUEUE_BYTES: usize = 32 << 20;

/// Write buffer of the pack file: small frames go to disk in larger
/// writes; a frame this size or larger is written straight through.
const PACK_BUFFER_BYTES: usize = 64 << 10;

/// Frames measured before the early stage may start.
const MEASURED_FRAMES: usize = 8;

/// Refused frame files one refusal names, at most: at this many the upload
/// stops being read (a body of nothing but bad frames is not read to its end).
const MAX_REFUSED_FRAMES: usize = 20;

/// One part of the body, in the order received.
enum UploadPart {
    /// The `model` field, already looked up.
    Model(Arc<Model>),
    /// The `params` field, as sent (validated when the upload is complete).
    Params(String),
    Frame {
        index: usize,
        name: String,
        bytes: Vec<u8>,
        _read_ahead: OwnedSemaphorePermit,
    },
    /// The body is complete.
    End,
}

/// A complete, checked upload.
#[derive(Debug)]
pub struct Received {
    pub model: Arc<Model>,
    pub frames: Vec<StoredFrame>,
    /// The run's parameters (canonical: what the run shows) and limits.
    pub job: AuditJob,
    pub early: EarlyStart,
    /// Removes the uploads unless the run takes them ([`Received::keep`]).
    cleanup: UploadGuard,
}

impl Received {
    /// The run's row is committed: the uploads are the run's now.
    pub fn keep(&mut self) {
        self.cleanup.0 = None;
    }
}

/// The intake thread of one upload.
#[derive(Debug)]
pub struct Intake {
    tx: mpsc::Sender<UploadPart>,
    read_ahead: Arc<Semaphore>,
    /// `Err(None)`: the body ended without [`Intake::finish`] (dropped, failed
    /// in the request task); `Err(Some(e))`: a part was rejected.
    thread: tokio::task::JoinHandle<Result<Received, Option<ApiError>>>,
}

impl Intake {
    /// Starts the intake of run `id` (its uploads go to the store's folder for it).
    pub fn start(store: Arc<Store>, runner: Arc<Runner>, limits: Limits, id: String) -> Self {
        let (tx, rx) = mpsc::channel(READ_AHEAD_PARTS);
        let thread = tokio::task::spawn_blocking(move || {
            let cleanup = UploadGuard(Some(store.upload_dir(&id)));
            let mut state = IntakeState {
                store,
                runner,
                limits,
                id,
                model: None,
                params_text: None,
                frames: Vec::new(),
                unchecked: Vec::new(),
                pack: None,
                packed_bytes: 0,
                early: None,
                ahead: Ablated::default(),
                may_claim: true,
                refused: Vec::new(),
                contents: HashMap::new(),
                waiting: Duration::ZERO,
                working: Duration::ZERO,
                measured: 0,
            };
            match state.run(rx) {
                Ok(()) => state.complete(cleanup),
                Err(e) => {
                    state.end_early();
                    drop(cleanup);
                    Err(e)
                }
            }
        });
        Self { tx, read_ahead: Arc::new(Semaphore::new(READ_AHEAD_BYTES)), thread }
    }

    /// Hands over the looked-up model.
    pub async fn model(&self, model: Arc<Model>) -> Result<(), IntakeStopped> {
        self.tx.send(UploadPart::Model(model)).await.map_err(|_| IntakeStopped)
    }

    pub async fn params(&self, text: String) -> Result<(), IntakeStopped> {
        self.tx.send(UploadPart::Params(text)).await.map_err(|_| IntakeStopped)
    }

    /// Hands over a received frame file; waits while the intake is more than
    /// [`READ_AHEAD_BYTES`] behind.
    pub async fn frame(&self, index: usize, name: String, bytes: Vec<u8>) -> Result<(), IntakeStopped> {
        // The budget is a u32 count of permits; a frame over it takes it all.
        let cost = u32::try_from(bytes.len().clamp(1, READ_AHEAD_BYTES)).unwrap_or(u32::MAX);
        let permit = Arc::clone(&self.read_ahead).acquire_many_owned(cost).await.map_err(|_| IntakeStopped)?;
        self.tx.send(UploadPart::Frame { index, name, bytes, _read_ahead: permit }).await.map_err(|_| IntakeStopped)
    }

    /// The body is complete: waits for the last checks.
    pub async fn finish(self) -> Result<Received, ApiError> {
        // A send that fails means the intake already stopped with an error.
        let _ = self.tx.send(UploadPart::End).await;
        drop(self.tx);
        match self.thread.await {
            Ok(Ok(received)) => Ok(received),
            Ok(Err(Some(e))) => Err(e),
            Ok(Err(None)) => Err(ApiError::internal("the upload intake ended before the body did")),
            Err(e) => Err(ApiError::internal(e)),
        }
    }

    /// The request failed with `error`: the intake stops and cleans up, and
    /// a problem it found in an earlier part is returned instead.
    pub async fn abandon(self, error: UploadError) -> ApiError {
        drop(self.tx);
        match (self.thread.await, error) {
            (Ok(Err(Some(earlier))), UploadError::Refused(why)) => checked_until(earlier, &why),
            (Ok(Err(Some(earlier))), UploadError::IntakeStopped) => earlier,
            (Ok(_), UploadError::Refused(e)) => e,
            (Ok(_), UploadError::IntakeStopped) => ApiError::internal("the upload intake stopped without saying why"),
            (Err(e), _) => ApiError::internal(e),
        }
    }
}

enum IntakeStep {
    Next,
    End,
}

/// The intake has stopped (a part was rejected); [`Intake::abandon`] says why.
#[derive(Debug)]
pub struct IntakeStopped;

/// Why reading an upload stopped.
#[derive(Debug)]
pub enum UploadError {
    /// The request itself is refused.
    Refused(ApiError),
    /// The intake stopped taking parts: it found a problem in an earlier one,
    /// which [`Intake::abandon`] returns.
    IntakeStopped,
}

impl From<ApiError> for UploadError {
    fn from(e: ApiError) -> Self {
        Self::Refused(e)
    }
}

impl From<IntakeStopped> for UploadError {
    fn from(_: IntakeStopped) -> Self {
        Self::IntakeStopped
    }
}

struct IntakeState {
    store: Arc<Store>,
    runner: Arc<Runner>,
    limits: Limits,
    id: String,
    model: Option<Arc<Model>>,
    params_text: Option<String>,
    frames: Vec<StoredFrame>,
    /// Frames received before the model field, checked when it comes: their
    /// places in `frames` (not their indices in the body, which count the
    /// refused frames too, never stored).
    unchecked: Vec<usize>,
    /// The run's frames.pack, written as frames arrive, and its length so far.
    pack: Option<BufWriter<std::fs::File>>,
    packed_bytes: u64,
    early: Option<(EarlyAblation, JobPermit)>,
    ahead: Ablated,
    /// False once claiming failed for a reason that will not pass.
    may_claim: bool,
    /// Frame files refused so far, by their index in the body: the upload
    /// fails when the body ends, naming them all in body order (or at the
    /// [`MAX_REFUSED_FRAMES`]th). A frame sent before the model is refused
    /// only when the model comes, after later ones.
    refused: Vec<(usize, ApiError)>,
    /// Every frame file so far by its bytes in short, to find copies.
    contents: HashMap<Contents, Vec<Sent>>,
    /// Time spent waiting for the next part, and working on parts.
    waiting: Duration,
    working: Duration,
    /// Frames whose wait and work are counted.
    measured: usize,
}

impl IntakeState {
    fn run(&mut self, mut rx: mpsc::Receiver<UploadPart>) -> Result<(), Option<ApiError>> {
        std::fs::create_dir_all(self.store.upload_dir(&self.id)).map_err(|e| Some(ApiError::internal(e)))?;
        // One file for all frames: a file per frame costs a create (and on
        // delete an unlink) each, more than checking a small frame does.
        let pack = std::fs::File::create(self.store.pack_path(&self.id)).map_err(|e| Some(ApiError::internal(e)))?;
        self.pack = Some(BufWriter::with_capacity(PACK_BUFFER_BYTES, pack));
        let runtime = tokio::runtime::Handle::current();
        loop {
            let asked = Instant::now();
            let part = if self.early.is_some() {
                let Ok(part) = runtime.block_on(tokio::time::timeout(EARLY_IDLE, rx.recv())) else {
                    self.end_early();
                    continue;
                };
                part
            } else {
                rx.blocking_recv()
            };
            let received = Instant::now();
            // Only the gaps between frames tell the link from the CPU: the
            // wait for the first one includes the request's own start.
            let between_frames = matches!(part, Some(UploadPart::Frame { index, .. }) if index > 0);
            let outcome = self.take(part);
            if between_frames {
                self.waiting += received - asked;
                self.working += received.elapsed();
                self.measured += 1;
            }
            match outcome? {
                IntakeStep::Next => {}
                IntakeStep::End => return Ok(()),
            }
        }
    }

    fn take(&mut self, part: Option<UploadPart>) -> Result<IntakeStep, Option<ApiError>> {
        match part {
            // The request stopped: a refused frame before it is the first problem.
            None => return Err((!self.refused.is_empty()).then(|| self.refusal())),
            Some(UploadPart::End) => {
                if !self.refused.is_empty() {
                    return Err(Some(self.refusal()));
                }
                self.flush_pack().map_err(Some)?;
                return Ok(IntakeStep::End);
            }
            Some(UploadPart::Model(model)) => {
                self.model = Some(Arc::clone(&model));
                if !self.unchecked.is_empty() {
                    self.flush_pack().map_err(Some)?;
                }
                for place in std::mem::take(&mut self.unchecked) {
                    let bytes = self.stored_bytes(place).map_err(Some)?;
                    let stored = &self.frames[place];
                    if let Err(e) = check_frame(&bytes, &stored.name, Some(&model), &self.limits.frame_limits()) {
                        let index = stored.index;
                        self.refuse(index, e).map_err(Some)?;
                    }
                }
            }
            Some(UploadPart::Params(text)) => {
                // Results computed with other parameters would be void.
                self.end_early();
                // Checked as it comes, so that bad parameters sent before a
                // bad frame are the first problem; after one, the frames are.
                if let Err(e) = job_of(Some(&text), &self.limits) {
                    return Err(Some(if self.refused.is_empty() { e } else { checked_until(self.refusal(), &e) }));
                }
                self.params_text = Some(text);
            }
            Some(UploadPart::Frame { index, name, bytes, _read_ahead }) => self.frame(index, name, &bytes).map_err(Some)?,
        }
        Ok(IntakeStep::Next)
    }

    fn frame(&mut self, index: usize, name: String, bytes: &[u8]) -> Result<(), ApiError> {
        if let Some(copy) = self.copy_of(index, &name, bytes)? {
            return self.refuse(index, copy);
        }
        let model = self.model.clone();
        let frame = match check_frame(bytes, &name, model.as_deref(), &self.limits.frame_limits()) {
            Ok(frame) => frame,
            Err(e) => return self.refuse(index, e),
        };
        match &model {
            Some(model) => {
                let spare_cpu = self.measured >= MEASURED_FRAMES && self.waiting > self.working;
                if spare_cpu && self.early.is_none() && self.may_claim {
                    self.claim(model);
                }
                if let (true, Some((early, _))) = (spare_cpu, &self.early) {
                    early.offer(index, frame, bytes.len());
                }
            }
            None => self.unchecked.push(self.frames.len()),
        }
        // Written in place: until the run's row is committed no one reads
        // this folder, and a crash mid-upload leaves an orphan the next
        // start removes.
        let pack = self.pack.as_mut().ok_or_else(|| ApiError::internal("the upload's pack file is not open"))?;
        pack.write_all(bytes).map_err(ApiError::internal)?;
        self.frames.push(StoredFrame { index, name, bytes: bytes.len() as u64, offset: Some(self.packed_bytes) });
        self.packed_bytes += bytes.len() as u64;
        Ok(())
    }

    /// The refusal of frame file `index` when its bytes are those of an
    /// earlier one; notes it among the files sent otherwise. Equal hashes of
    /// a stored frame are confirmed against its bytes in the pack; a refused
    /// frame's bytes are not kept, and the upload fails either way.
    fn copy_of(&mut self, index: usize, name: &str, bytes: &[u8]) -> Result<Option<ApiError>, ApiError> {
        let contents = Contents::of(bytes);
        let candidates: Vec<(usize, String, usize)> =
            (self.contents.get(&contents).into_iter().flatten()).map(|sent| (sent.index, sent.name.clone(), sent.place)).collect();
        let mut earlier = None;
        for (first, first_name, place) in candidates {
            // Stored if the frame at its place is it: a refused file never
            // took one (the next stored file did).
            let stored = self.frames.get(place).is_some_and(|f| f.index == first);
            let same = if stored {
                self.flush_pack()?;
                self.stored_bytes(place)? == bytes
            } else {
                true
            };
            if same {
                earlier = Some((first, first_name));
                break;
            }
        }
        if let Some((first, first_name)) = earlier {
            return Ok(Some(ApiError::InvalidFrame(format!(
                "frame file `{name}` (file {}) has the same bytes as file {}, `{first_name}`: {COPY_COUNTS_TWICE}; send each frame once",
                index + 1,
                first + 1
            ))));
        }
        // Stored at this place if it passes its checks.
        let place = self.frames.len();
        self.contents.entry(contents).or_default().push(Sent { index, name: name.to_string(), place });
        Ok(None)
    }

    /// The bytes of the stored frame at `place`, read back from the pack
    /// (flushed by the caller).
    fn stored_bytes(&self, place: usize) -> Result<Vec<u8>, ApiError> {
        let source = self.store.frame_source(&self.id, &self.frames[place]);
        read_bytes(&source, &self.limits.frame_limits())
            .map_err(|problems| ApiError::internal(problems.iter().map(ToString::to_string).collect::<Vec<_>>().join("; ")))
    }

    /// Notes a refused frame file: the upload will fail, so no early stage
    /// runs for it any more (its results would be void); the rest of the
    /// body is still checked, until [`MAX_REFUSED_FRAMES`].
    fn refuse(&mut self, index: usize, e: ApiError) -> Result<(), ApiError> {
        self.may_claim = false;
        self.end_early();
        self.refused.push((index, e));
        if self.refused.len() >= MAX_REFUSED_FRAMES { Err(self.refusal()) } else { Ok(()) }
    }

    /// The refusal of the upload for its refused frame files: one file's
    /// error as it is; several, the first's code (in body order) and every
    /// file's message, a line each.
    fn refusal(&mut self) -> ApiError {
        let mut refused = std::mem::take(&mut self.refused);
        refused.sort_by_key(|(index, _)| *index);
        if refused.len() <= 1 {
            return refused.pop().map_or_else(|| ApiError::internal("an upload refused for no frame"), |(_, e)| e);
        }
        let stopped = if refused.len() >= MAX_REFUSED_FRAMES {
            format!(" (the server checks no further than the {MAX_REFUSED_FRAMES}th)")
        } else {
            String::new()
        };
        // Two files of one name (from two folders) refused for the same
        // reason would read as one line twice: such lines name their file.
        let lines: Vec<String> = refused
            .iter()
            .map(|(index, e)| {
                let line = e.message();
                let repeated = refused.iter().filter(|(_, other)| other.message() == line).count() > 1;
                if repeated { format!("{line} (file {})", index + 1) } else { line.to_string() }
            })
            .collect();
        let message = format!("{} frame files were refused{stopped}:\n{}", refused.len(), lines.join("\n"));
        match refused.into_iter().next() {
            Some((_, ApiError::FrameDoesNotFitModel(_))) => ApiError::FrameDoesNotFitModel(message),
            _ => ApiError::InvalidFrame(message),
        }
    }

    fn flush_pack(&mut self) -> Result<(), ApiError> {
        self.pack.as_mut().map_or(Ok(()), Write::flush).map_err(ApiError::internal)
    }

    /// Starts the early stage when a job is free and the parameters so far are valid.
    fn claim(&mut self, model: &Arc<Model>) {
        let Ok(job) = job_of(self.params_text.as_deref(), &self.limits) else {
            self.may_claim = false; // the upload will be refused at its end
            return;
        };
        if let Some((permit, planners)) = self.runner.claim(model) {
            self.early = Some((EarlyAblation::start(planners, job, EARLY_QUEUE_BYTES), permit));
        }
    }

    /// Stops the early stage (its results stay) and gives back its job and sessions.
    fn end_early(&mut self) {
        if let (Some((early, _permit)), Some(model)) = (self.early.take(), &self.model) {
            model.checkin(early.finish(&mut self.ahead));
        }
    }

    /// The body is complete: the checks that need all of it.
    fn complete(mut self, cleanup: UploadGuard) -> Result<Received, Option<ApiError>> {
        match self.final_checks() {
            Ok((model, job)) => {
                let early = EarlyStart { ahead: self.ahead, running: self.early };
                Ok(Received { model, frames: self.frames, job, early, cleanup })
            }
            Err(e) => {
                self.end_early();
                Err(Some(e))
            }
        }
    }

    fn final_checks(&self) -> Result<(Arc<Model>, AuditJob), ApiError> {
        let Some(model) = self.model.clone() else { return Err(ApiError::MissingModel) };
        if self.frames.is_empty() {
            return Err(ApiError::NoFrames);
        }
        Ok((model, job_of(self.params_text.as_deref(), &self.limits)?))
    }
}

/// A frame file of the upload, as [`IntakeState::copy_of`] remembers it.
struct Sent {
    /// Its place among the frame files of the body.
    index: usize,
    name: String,
    /// Its place in `frames`, if its checks passed.
    place: usize,
}

/// The refusal of the frames checked before the request stopped for `why`
/// (a limit, a timeout, a malformed body): it says so, since the files after
/// that point were not checked and could be refused too.
fn checked_until(refusal: ApiError, why: &ApiError) -> ApiError {
    let noted = |m: &str| format!("{m}\nthe upload was not checked further: {}", why.message());
    match refusal {
        ApiError::InvalidFrame(m) => ApiError::InvalidFrame(noted(&m)),
        ApiError::FrameDoesNotFitModel(m) => ApiError::FrameDoesNotFitModel(noted(&m)),
        other => other,
    }
}

/// Removes a half-received upload unless disarmed.
#[derive(Debug)]
struct UploadGuard(Option<PathBuf>);

impl Drop for UploadGuard {
    fn drop(&mut self) {
        if let Some(dir) = self.0.take() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

/// The job an upload's `params` field asks for (absent: the defaults).
fn job_of(params_text: Option<&str>, limits: &Limits) -> Result<AuditJob, ApiError> {
    let run = RunParams::from_request(params_text).map_err(|e| ApiError::InvalidParams(format!("params: {e}")))?;
    Ok(AuditJob { run, limits: limits.frame_limits() })
}

/// Validates one frame file and, when the model is known, against it.
fn check_frame(bytes: &[u8], name: &str, model: Option<&Model>, limits: &FrameLimits) -> Result<Frame, ApiError> {
    let frame = parse_frame(bytes, Path::new(name), limits).map_err(|problems| {
        let problems: Vec<String> = problems.iter().map(ToString::to_string).collect();
        ApiError::InvalidFrame(format!("frame file `{name}`: {}", problems.join("; ")))
    })?;
    if let Some(m) = model {
        m.checker
            .check_frame(&frame)
            .map_err(|why| ApiError::FrameDoesNotFitModel(format!("frame file `{name}` does not fit model `{}`: {why}", m.info.name)))?;
    }
    Ok(frame)
}
