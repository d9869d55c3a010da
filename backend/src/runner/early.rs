//! The ablation stage run ahead of its run, on the frames of an upload as
//! they arrive (the server's intake feeds it), and the results a run takes
//! over when they were computed for its parameters.

use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError, mpsc};

use cadet_api::RunParams;

use super::{AuditJob, StageResult, ablate};
use crate::engine::OnnxPlanner;
use crate::frames::Frame;

/// Stage-1 results computed ahead of a run, by index into its sources, and
/// the parameters they were computed with.
#[derive(Default)]
pub struct Ablated {
    computed_for: Option<RunParams>,
    pub(super) results: HashMap<usize, Result<StageResult, String>>,
}

impl std::fmt::Debug for Ablated {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ablated").field("computed_for", &self.computed_for).field("frames", &self.results.len()).finish()
    }
}

impl Ablated {
    /// How many frames are done.
    pub fn len(&self) -> usize {
        self.results.len()
    }

    pub fn is_empty(&self) -> bool {
        self.results.is_empty()
    }

    /// Stage 1 depends on rho_lo, the minimum score, the removal operator
    /// and the prior's reach only, but any change of parameters voids the
    /// results: a narrower test would have to follow every change of
    /// `stage_one`.
    pub(super) fn fits(&self, job: &AuditJob) -> bool {
        self.computed_for == Some(job.run)
    }
}

/// What an early worker hands back: its planner and `(index, result)` per frame.
type EarlyWorker = (OnnxPlanner, Vec<(usize, Result<StageResult, String>)>);

/// Stage 1 run on frames as they arrive, before the run that needs it
/// exists: the server feeds it each checked frame of an upload, so the
/// ablation passes overlap the upload. It is best effort: a frame offered
/// while its queue is full is declined and left to the run's own stage 1,
/// so the upload never waits for it and memory stays bounded.
#[derive(Debug)]
pub struct EarlyAblation {
    job: AuditJob,
    tx: mpsc::Sender<(usize, Frame, usize)>,
    /// Bytes of the frames offered and not yet ablated.
    queued: Arc<AtomicUsize>,
    queue_bytes: usize,
    workers: Vec<std::thread::JoinHandle<EarlyWorker>>,
}

impl EarlyAblation {
    /// One thread per planner, for `job`; at most `queue_bytes` of frames
    /// wait (counted by their file size; one larger frame may wait alone).
    pub fn start(planners: Vec<OnnxPlanner>, job: AuditJob, queue_bytes: usize) -> Self {
        let (tx, rx) = mpsc::channel::<(usize, Frame, usize)>();
        let rx = Arc::new(Mutex::new(rx));
        let queued = Arc::new(AtomicUsize::new(0));
        let workers = planners
            .into_iter()
            .map(|planner| {
                let (rx, queued) = (Arc::clone(&rx), Arc::clone(&queued));
                std::thread::spawn(move || {
                    let mut done = Vec::new();
                    loop {
                        let next = rx.lock().unwrap_or_else(PoisonError::into_inner).recv();
                        let Ok((index, frame, bytes)) = next else { break };
                        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| ablate(&planner, &frame, &job)))
                            .unwrap_or_else(|panic| Err(super::panicked(&*panic)));
                        queued.fetch_sub(bytes, Ordering::AcqRel);
                        done.push((index, result));
                    }
                    (planner, done)
                })
            })
            .collect();
        Self { job, tx, queued, queue_bytes, workers }
    }

    /// Offers `sources[index]` (already checked against the planner, `bytes`
    /// long as a file); false when it is declined because the queue is full.
    pub fn offer(&self, index: usize, frame: Frame, bytes: usize) -> bool {
        let waiting = self.queued.load(Ordering::Acquire);
        if waiting > 0 && waiting + bytes > self.queue_bytes {
            return false;
        }
        self.queued.fetch_add(bytes, Ordering::AcqRel);
        self.tx.send((index, frame, bytes)).is_ok()
    }

    /// Waits for the frames taken so far, adds their results to `into` and
    /// gives the planners back. Results for another job than `into`'s
    /// replace them (an empty `into` takes this job).
    pub fn finish(self, into: &mut Ablated) -> Vec<OnnxPlanner> {
        drop(self.tx);
        let key = self.job.run;
        if into.computed_for != Some(key) {
            *into = Ablated { computed_for: Some(key), results: HashMap::new() };
        }
        let mut planners = Vec::new();
        for worker in self.workers {
            // A worker's panics are caught per frame; one that still died
            // loses its planner and its results, which the run recomputes.
            if let Ok((planner, done)) = worker.join() {
                planners.push(planner);
                into.results.extend(done);
            }
        }
        planners
    }
}
