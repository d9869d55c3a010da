//! The server's audit runs: a bounded queue in front of a fixed number of
//! concurrent runs, each audited by [`crate::runner`] on blocking threads,
//! every event committed to the [`Store`] before it is announced.
//!
//! Capacity is counted in slots: a slot is taken before an upload is read
//! (so a full server refuses before receiving megabytes) and given back when
//! the run ends. `jobs` runs execute at once; the rest wait in the queue.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

use cadet_api::{ErrorCode, EventKind, Phase, Progress, RunStatus, StreamError};
use cadet_core::record::FrameRecord;
use tokio::sync::{OwnedSemaphorePermit, Semaphore, watch};

use super::models::{CheckoutError, Model};
use super::store::{Appended, Finish, Store, StoreError, StoredEvent};
use crate::engine::OnnxPlanner;
use crate::frames::source::FrameSource;
use crate::output::write_audit_report;
use crate::runner::{Ablated, AuditJob, Cancelled, EarlyAblation, FramesError, Observer, audit_frames};
use crate::settings::EngineSettings;

/// Wall time in milliseconds since the epoch: what runs are stamped with.
pub(crate) fn now_ms() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as i64)
}

/// A run in flight: its newest event number, and its stop flag.
#[derive(Debug)]
pub(crate) struct LiveRun {
    pub events: watch::Sender<u64>,
    pub cancel: AtomicBool,
    /// Wakes the run while it waits in the queue, so a cancelled run leaves
    /// at once instead of when a job frees up.
    cancelled: tokio::sync::Notify,
    /// Stopped to be deleted: it ends without a status of its own (not
    /// interrupted: there is nothing to resume).
    deleting: AtomicBool,
}

impl LiveRun {
    fn new() -> Self {
        Self {
            events: watch::channel(0).0,
            cancel: AtomicBool::new(false),
            cancelled: tokio::sync::Notify::new(),
            deleting: AtomicBool::new(false),
        }
    }

    /// Stops the run at its next frame, or (queued) before it starts.
    fn stop(&self) {
        self.cancel.store(true, Ordering::Release);
        self.cancelled.notify_one();
    }
}

/// Everything a run needs, ready to execute.
#[derive(Debug)]
pub(crate) struct RunSpec {
    pub id: String,
    pub model: Arc<Model>,
    pub sources: Vec<FrameSource>,
    pub job: AuditJob,
    /// Stage-1 work done while the upload arrived.
    pub early: EarlyStart,
}

/// One of the `jobs` places to execute, taken before its run exists.
#[derive(Debug)]
pub(crate) struct JobPermit(OwnedSemaphorePermit);

/// What an upload did of its run's stage 1 while it arrived: the results,
/// and the early stage still at work on the job it claimed, if any.
#[derive(Debug, Default)]
pub(crate) struct EarlyStart {
    pub ahead: Ablated,
    pub running: Option<(EarlyAblation, JobPermit)>,
}

/// A reserved place in the queue; given back when dropped.
#[derive(Debug)]
pub struct QueuePlace {
    runner: Arc<Runner>,
}

impl Drop for QueuePlace {
    fn drop(&mut self) {
        self.runner.pending.fetch_sub(1, Ordering::AcqRel);
    }
}

/// Queue and executors.
#[derive(Debug)]
pub struct Runner {
    store: Arc<Store>,
    engine: EngineSettings,
    /// ONNX sessions (threads) per run.
    workers: usize,
    /// Runs at once + runs waiting.
    capacity: usize,
    pending: AtomicUsize,
    jobs: Arc<Semaphore>,
    live: Mutex<HashMap<String, Arc<LiveRun>>>,
    stopping: AtomicBool,
}

impl Runner {
    pub(crate) fn new(store: Arc<Store>, engine: EngineSettings, workers: usize, jobs: usize, queue: usize) -> Arc<Self> {
        Arc::new(Self {
            store,
            engine,
            workers: workers.max(1),
            capacity: jobs.max(1) + queue,
            pending: AtomicUsize::new(0),
            jobs: Arc::new(Semaphore::new(jobs.max(1))),
            live: Mutex::default(),
            stopping: AtomicBool::new(false),
        })
    }

    fn live_map(&self) -> std::sync::MutexGuard<'_, HashMap<String, Arc<LiveRun>>> {
        self.live.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// A place in the queue, or None when the queue is full or the server is stopping.
    pub fn try_reserve(self: &Arc<Self>) -> Option<QueuePlace> {
        if self.stopping.load(Ordering::Acquire) {
            return None;
        }
        let taken = self.pending.fetch_add(1, Ordering::AcqRel);
        let place = QueuePlace { runner: Arc::clone(self) };
        (taken < self.capacity).then_some(place)
    }

    pub(crate) fn stopping(&self) -> bool {
        self.stopping.load(Ordering::Acquire)
    }

    /// A free job and one session per worker, for an upload whose frames
    /// start their ablation stage as they arrive. None when every job is
    /// taken (or queued for), the server is stopping, or the head does not load.
    pub(crate) fn claim(&self, model: &Model) -> Option<(JobPermit, Vec<OnnxPlanner>)> {
        if self.stopping() {
            return None;
        }
        let permit = Arc::clone(&self.jobs).try_acquire_owned().ok()?;
        match model.checkout(self.workers, &self.engine) {
            Ok(planners) => Some((JobPermit(permit), planners)),
            Err(e) => {
                eprintln!("cadet serve: loading model `{}` for an upload: {e:#}", model.info.name);
                None
            }
        }
    }

    /// The in-flight state of run `id`, if it is queued or running here.
    pub(crate) fn live(&self, id: &str) -> Option<Arc<LiveRun>> {
        self.live_map().get(id).cloned()
    }

    /// Queues a stored run; one whose upload claimed a job starts at once.
    pub(crate) fn start(self: &Arc<Self>, place: QueuePlace, spec: RunSpec) {
        let live = Arc::new(LiveRun::new());
        self.live_map().insert(spec.id.clone(), Arc::clone(&live));
        self.spawn(place, spec, live);
    }

    /// Queues an interrupted run again if it still is one, and says whether
    /// it did. The status moves from interrupted to queued and the run
    /// enters the live map under the map's lock: of two resumes at once one
    /// starts it (the other, or one after the run has finished, finds it
    /// live or no longer interrupted), and a delete either finds it live and
    /// stops it, or has removed it before the status can move.
    pub(crate) fn resume(self: &Arc<Self>, place: QueuePlace, spec: RunSpec) -> Result<bool, StoreError> {
        let mut live_map = self.live_map();
        if live_map.contains_key(&spec.id) || !self.store.requeue_interrupted(&spec.id, now_ms())? {
            return Ok(false);
        }
        let live = Arc::new(LiveRun::new());
        live_map.insert(spec.id.clone(), Arc::clone(&live));
        drop(live_map);
        self.spawn(place, spec, live);
        Ok(true)
    }

    fn spawn(self: &Arc<Self>, place: QueuePlace, mut spec: RunSpec, live: Arc<LiveRun>) {
        let runner = Arc::clone(self);
        let (early, claimed) = spec.early.running.take().unzip();
        tokio::spawn(async move {
            let permit = if let Some(JobPermit(permit)) = claimed {
                Some(permit)
            } else {
                tokio::select! {
                    permit = Arc::clone(&runner.jobs).acquire_owned() => permit.ok(),
                    () = live.cancelled.notified() => None,
                }
            };
            let id = spec.id.clone();
            if permit.is_none() || runner.stopping() || live.cancel.load(Ordering::Acquire) {
                if !live.deleting.load(Ordering::Acquire) {
                    runner.interrupt(&id);
                }
                if let Some(early) = early {
                    // Its sessions go back to the pool; its results are void without the run.
                    let model = Arc::clone(&spec.model);
                    let _ = tokio::task::spawn_blocking(move || model.checkin(early.finish(&mut Ablated::default()))).await;
                }
            } else {
                let (r, l) = (Arc::clone(&runner), Arc::clone(&live));
                if tokio::task::spawn_blocking(move || r.execute(spec, early, &l)).await.is_err() {
                    eprintln!("cadet serve: run {id}: the audit thread panicked");
                    runner.interrupt(&id);
                }
            }
            runner.live_map().remove(&id);
            // Wake streams waiting on this run so they see its final status.
            live.events.send_modify(|_| {});
            drop(permit);
            drop(place);
        });
    }

    fn interrupt(&self, id: &str) {
        if let Err(e) = self.store.set_status(id, RunStatus::Interrupted, now_ms()) {
            eprintln!("cadet serve: run {id}: cannot mark it interrupted: {e}");
        }
    }

    /// Audits one run on this (blocking) thread.
    fn execute(&self, spec: RunSpec, early: Option<EarlyAblation>, live: &Arc<LiveRun>) {
        let RunSpec { id, model, sources, job, early: started_early } = spec;
        let mut ahead = started_early.ahead;
        // The early stage's sessions become the run's once its last frames are done.
        let early_planners = early.map(|e| e.finish(&mut ahead)).unwrap_or_default();
        let id = id.as_str();
        let store = &self.store;
        let started = store.set_status(id, RunStatus::Running, now_ms());
        if !matches!(started, Ok(true)) {
            if let Err(e) = started {
                eprintln!("cadet serve: run {id}: {e}");
            } // else deleted while queued
            model.checkin(early_planners);
            return;
        }
        let writer = EventWriter::spawn(Arc::clone(store), id.to_string(), Arc::clone(live));
        let mut observer = StoreObserver { store, id, live, writer: Some(writer), seq: 0 };
        let count = self.workers.min(sources.len()).max(1);
        let planners = if early_planners.is_empty() { model.checkout(count, &self.engine) } else { Ok(early_planners) };
        let planners = match planners {
            Ok(p) => p,
            Err(e) => {
                eprintln!("cadet serve: run {id}: loading the model: {e:#}");
                match e {
                    CheckoutError::Changed { .. } => observer.fail(
                        ErrorCode::ModelChanged,
                        &format!("{e}: the run would mix two heads' plans; upload the frames again as a new run"),
                    ),
                    CheckoutError::Load(_) | CheckoutError::Read(_) => {
                        observer.fail(ErrorCode::ModelUnavailable, "the model could not be loaded for this run; see the server log");
                    }
                }
                return;
            }
        };
        let result = audit_frames(&sources, &planners, &job, Some(ahead), &live.cancel, &mut observer);
        model.checkin(planners);
        // Every event is committed before the run's final state is.
        let writer = observer.writer.take().map(EventWriter::close);
        let gone = writer.as_ref().is_some_and(|w| w.gone);
        let (failure, differs) = writer.map_or((None, None), |w| (w.failure, w.differs));
        if let Some(problem) = failure {
            eprintln!("cadet serve: run {id}: storing events: {problem}");
            observer.fail(ErrorCode::Internal, "internal error while storing the run's events; see the server log");
            return;
        }
        if let Some(seq) = differs {
            observer.fail_changed_upload(seq);
            return;
        }
        match result {
            Ok(audited) => {
                if audited.ablated_ahead > 0 {
                    eprintln!(
                        "cadet serve: run {id}: {} of {} frames were ablated while the upload arrived",
                        audited.ablated_ahead,
                        sources.len()
                    );
                }
                let report = write_audit_report(&store.report_dir(id), &audited.summary, &job.run.params(), &audited.figure_frames);
                if let Err(e) = report {
                    // The stream and the summary are the result; the figures are a view of it.
                    eprintln!("cadet serve: run {id}: writing the report files: {e:#}");
                }
                let summary = match serde_json::to_string(&audited.summary) {
                    Ok(s) => s,
                    Err(e) => {
                        eprintln!("cadet serve: run {id}: {e}");
                        observer.fail(ErrorCode::Internal, "internal error while finishing the run; see the server log");
                        return;
                    }
                };
                // Resumed, the run ends where its first try had got to, or later.
                match store.last_seq(id) {
                    Ok(last) if last > observer.seq => return observer.fail_changed_upload(observer.seq + 1),
                    Ok(_) => {}
                    Err(e) => eprintln!("cadet serve: run {id}: {e}"),
                }
                observer.seq += 1;
                if let Err(e) = store.finish(id, observer.seq, &Finish::Done { summary: &summary }, now_ms()) {
                    eprintln!("cadet serve: run {id}: storing the summary: {e}");
                }
                observer.announce();
            }
            Err(_) if gone => {} // deleted mid-run: nothing to keep
            Err(e) if e.is::<Cancelled>() => {
                if !live.deleting.load(Ordering::Acquire) {
                    self.interrupt(id);
                }
            }
            // The frames' fault is the user's to hear in full; any other
            // failure is the program's: logged here, and the client told where to look.
            Err(e) if e.is::<FramesError>() => observer.fail(ErrorCode::AuditFailed, &format!("{e:#}")),
            Err(e) => {
                eprintln!("cadet serve: run {id}: {e:#}");
                observer.fail(ErrorCode::Internal, "internal error while auditing; see the server log");
            }
        }
    }

    /// Stops run `id` for its deletion (queued: before it starts; running:
    /// at its next frame) and waits until nothing of it runs any more: no
    /// event, status, summary or report file of it is written after this
    /// returns.
    pub(crate) async fn stop_for_delete(&self, id: &str) {
        let Some(live) = self.live(id) else { return };
        let mut changes = live.events.subscribe();
        live.deleting.store(true, Ordering::Release);
        live.stop();
        drop(live);
        // The run leaves the live map when its task is done, then signals.
        while self.live(id).is_some() {
            let _ = tokio::time::timeout(Duration::from_millis(50), changes.changed()).await;
        }
    }

    /// Shutdown: no new runs; running ones get `grace` to finish, then stop
    /// at their next frame and are marked interrupted (their events so far
    /// are kept, and `POST /api/audits/{id}/resume` continues them).
    pub(crate) async fn shutdown(&self, grace: Duration) {
        self.stopping.store(true, Ordering::Release);
        // Running and queued: a queued run is interrupted as the queue closes.
        let at_start: Vec<String> = self.live_map().keys().cloned().collect();
        self.jobs.close();
        let busy = |r: &Runner| !r.live_map().is_empty();
        let deadline = tokio::time::Instant::now() + grace;
        if busy(self) {
            eprintln!("cadet serve: waiting up to {} s for running audits", grace.as_secs());
        }
        while busy(self) && tokio::time::Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let left: Vec<Arc<LiveRun>> = self.live_map().values().cloned().collect();
        for l in &left {
            l.stop();
        }
        // A frame in flight finishes first; a frame is well under a second here.
        let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
        while busy(self) && tokio::time::Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        // Counted from the store: those that finished in the grace are not.
        let store = Arc::clone(&self.store);
        let counted = tokio::task::spawn_blocking(move || {
            at_start.iter().filter(|id| matches!(store.run(id), Ok(Some(info)) if info.status == RunStatus::Interrupted)).count()
        });
        let interrupted = counted.await.unwrap_or(left.len());
        if interrupted > 0 {
            eprintln!("cadet serve: {interrupted} audit(s) interrupted (running or queued); resume them after the restart");
        }
    }
}

/// How an event writer ended.
#[derive(Debug)]
struct Written {
    /// The run was deleted while it ran.
    gone: bool,
    /// A store error, logged by the run.
    failure: Option<String>,
    /// Resumed, the run computed this event otherwise than it was stored.
    differs: Option<u64>,
}

impl Written {
    /// No more events are stored.
    fn stopped(&self) -> bool {
        self.gone || self.failure.is_some() || self.differs.is_some()
    }
}

/// Commits a run's events on its own thread, in groups: whatever arrived
/// within 20 ms (at most 64 events) goes into one transaction, then the
/// streams are told. A fast head (thousands of frames a second) would
/// otherwise spend more time committing than auditing; a slow one still
/// sees each event within 20 ms. Nothing is announced before it is stored.
#[derive(Debug)]
struct EventWriter {
    tx: mpsc::SyncSender<StoredEvent>,
    thread: std::thread::JoinHandle<Written>,
    stop: Arc<AtomicBool>,
}

const GROUP_EVENTS: usize = 64;
const GROUP_LINGER: Duration = Duration::from_millis(20);

impl EventWriter {
    fn spawn(store: Arc<Store>, id: String, live: Arc<LiveRun>) -> Self {
        let (tx, rx) = mpsc::sync_channel::<StoredEvent>(GROUP_EVENTS * 4);
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::spawn(move || {
            let mut written = Written { gone: false, failure: None, differs: None };
            let mut group: Vec<StoredEvent> = Vec::new();
            let mut first_at = std::time::Instant::now();
            let flush = |group: &mut Vec<StoredEvent>, written: &mut Written| {
                let Some(last) = group.last().map(|e| e.seq) else { return };
                if written.stopped() {
                    group.clear();
                    return;
                }
                match store.append_events(&id, group) {
                    Ok(Appended::Stored) => {
                        live.events.send_replace(last);
                    }
                    Ok(Appended::Gone) => written.gone = true,
                    Ok(Appended::Differs { seq }) => written.differs = Some(seq),
                    Err(e) => written.failure = Some(e.to_string()),
                }
                if written.stopped() {
                    flag.store(true, Ordering::Release);
                    live.cancel.store(true, Ordering::Release);
                }
                group.clear();
            };
            loop {
                let next = if group.is_empty() {
                    rx.recv().map_err(|_| mpsc::RecvTimeoutError::Disconnected)
                } else {
                    rx.recv_timeout(GROUP_LINGER.saturating_sub(first_at.elapsed()))
                };
                match next {
                    Ok(event) => {
                        if group.is_empty() {
                            first_at = std::time::Instant::now();
                        }
                        group.push(event);
                        if group.len() >= GROUP_EVENTS {
                            flush(&mut group, &mut written);
                        }
                    }
                    Err(mpsc::RecvTimeoutError::Timeout) => flush(&mut group, &mut written),
                    Err(mpsc::RecvTimeoutError::Disconnected) => {
                        flush(&mut group, &mut written);
                        break;
                    }
                }
            }
            written
        });
        Self { tx, thread, stop }
    }

    /// Queues an event; false once the writer has stopped (deleted run, store error).
    fn send(&self, event: StoredEvent) -> bool {
        !self.stop.load(Ordering::Acquire) && self.tx.send(event).is_ok()
    }

    /// Commits what is left and ends the thread.
    fn close(self) -> Written {
        drop(self.tx);
        self.thread.join().unwrap_or(Written { gone: false, failure: Some("the event writer panicked".into()), differs: None })
    }
}

/// Numbers the events (the same sequence on every run of the same input,
/// which is what lets a resumed run continue a stream) and hands them to
/// the writer.
struct StoreObserver<'a> {
    store: &'a Store,
    id: &'a str,
    live: &'a LiveRun,
    writer: Option<EventWriter>,
    seq: u64,
}

/// The run was deleted, or its events cannot be stored: stop auditing.
#[derive(Debug, thiserror::Error)]
#[error("the run's events can no longer be stored")]
struct EventsUnstorable;

impl StoreObserver<'_> {
    fn emit(&mut self, kind: EventKind, data: String) -> anyhow::Result<()> {
        self.seq += 1;
        let event = StoredEvent { seq: self.seq, kind, data };
        match &self.writer {
            Some(w) if w.send(event) => Ok(()),
            _ => Err(EventsUnstorable.into()),
        }
    }

    fn announce(&self) {
        self.live.events.send_replace(self.seq);
    }

    /// A resumed run whose frames no longer give the events stored before
    /// it was interrupted: event `seq` differs. Its stream would mix two
    /// audits, so the run fails and keeps the stream it had.
    fn fail_changed_upload(&mut self, seq: u64) {
        eprintln!("cadet serve: run {}: resumed, event {seq} differs from the one stored before the interruption", self.id);
        self.fail(
            ErrorCode::AuditFailed,
            &format!(
                "resumed, the run's stored frames no longer give the events they gave before the interruption (event {seq} differs): \
                 its upload on the server was changed or damaged; upload the frames again as a new run"
            ),
        );
    }

    fn fail(&mut self, code: ErrorCode, message: &str) {
        if let Some(w) = self.writer.take() {
            w.close();
        }
        self.seq += 1;
        let event = stream_error_json(&StreamError { code, frame: None, message: message.to_string(), fatal: true });
        match self.store.finish(self.id, self.seq, &Finish::Failed { event: &event, message }, now_ms()) {
            Ok(seq) => self.seq = seq,
            Err(e) => eprintln!("cadet serve: run {}: storing its failure: {e}", self.id),
        }
        self.announce();
    }
}

/// An `error` event's data (strings, a number, a bool: it always serialises).
fn stream_error_json(error: &StreamError) -> String {
    serde_json::to_string(error).unwrap_or_default()
}

/// Progress events per phase: the first, the last, and one per 1 % between
/// (by count, so a repeated run numbers its events the same way).
fn progress_due(done: usize, total: usize) -> bool {
    let step = (total / 100).max(1);
    done == 0 || done == total || done.is_multiple_of(step)
}

impl Observer for StoreObserver<'_> {
    fn progress(&mut self, phase: Phase, done: usize, total: usize) {
        if progress_due(done, total) {
            let data = serde_json::to_string(&Progress { phase, done, total }).unwrap_or_default();
            // A stopped writer also stops the audit at the next record.
            let _ = self.emit(EventKind::Progress, data);
        }
    }
    fn record(&mut self, _index: usize, record: &FrameRecord) -> anyhow::Result<()> {
        self.emit(EventKind::Frame, serde_json::to_string(record)?)
    }
    fn rejected(&mut self, index: usize, reason: &str) {
        let data =
            stream_error_json(&StreamError { code: ErrorCode::FrameFailed, frame: Some(index), message: reason.to_string(), fatal: false });
        let _ = self.emit(EventKind::Error, data);
    }
}

#[cfg(test)]
mod tests {
    use super::progress_due;

    #[test]
    fn progress_is_reported_about_every_percent_and_always_at_both_ends() {
        let due = |total| (0..=total).filter(|&d| progress_due(d, total)).count();
        assert_eq!(due(8), 9, "small runs report every frame");
        assert_eq!(due(100), 101);
        assert_eq!(due(3000), 101);
        assert_eq!(due(3050), 103, "0, 30, ..., 3030 and the last frame, off the step");
    }
}
