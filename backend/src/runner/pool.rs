//! The worker pool of the streaming audit: one thread per ONNX session,
//! results handed back in input order.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

use crate::engine::OnnxPlanner;

/// Runs `work` over `items` on one thread per planner and hands each result
/// to `done` in input order (a bounded reorder buffer keeps memory flat).
/// Workers take no new item once `cancel` is set; an error from `done` stops
/// the pool the same way and is returned.
pub(super) fn ordered_pool<T, R, W, D>(
    items: &[T],
    planners: &[OnnxPlanner],
    cancel: &AtomicBool,
    work: W,
    mut done: D,
) -> anyhow::Result<()>
where
    T: Sync,
    R: Send,
    W: Fn(&OnnxPlanner, &T) -> Result<R, String> + Sync,
    D: FnMut(usize, Result<R, String>) -> anyhow::Result<()>,
{
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let workers = planners.len().min(items.len()).max(1);
    let (tx, rx) = mpsc::sync_channel::<(usize, Result<R, String>)>(workers * 4);
    let mut failure = None;
    std::thread::scope(|scope| {
        for planner in &planners[..workers] {
            let tx = tx.clone();
            let (next, work, stop) = (&next, &work, &stop);
            scope.spawn(move || {
                while !cancel.load(Ordering::Relaxed) && !stop.load(Ordering::Relaxed) {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(item) = items.get(i) else { break };
                    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| work(planner, item)))
                        .unwrap_or_else(|panic| Err(super::panicked(&*panic)));
                    if tx.send((i, result)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let mut pending = BTreeMap::new();
        let mut expected = 0;
        for (i, r) in rx {
            if failure.is_some() {
                continue; // drain so the workers can finish
            }
            pending.insert(i, r);
            while let Some(r) = pending.remove(&expected) {
                if let Err(e) = done(expected, r) {
                    stop.store(true, Ordering::Relaxed);
                    failure = Some(e);
                    break;
                }
                expected += 1;
            }
        }
    });
    failure.map_or(Ok(()), Err)
}
