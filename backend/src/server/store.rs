//! Where runs are kept: one SQLite database (`cadet.sqlite3`) plus the
//! uploaded frame files and each run's figures under the data directory.
//!
//! Every streamed event is committed as it happens, so a client that comes
//! late, or a server that restarts, reads the same stream. SQLite's
//! transactions (WAL journal) make each write all-or-nothing: a kill -9
//! loses at most the event being written, never a half of one.
//!
//! Layout of `--data DIR`:
//! - `cadet.sqlite3` — runs, their frame files and their events;
//! - `uploads/<run id>/frames.pack` — a run's frame files one after another,
//!   each found by its offset and length in the `frames` table (runs stored
//!   by schema version 1 have `uploads/<run id>/<index>.safetensors` instead);
//! - `runs/<run id>/` — summary.md and the SVG figures of a finished run.

// SQLite stores integers as i64; indices, sizes and event numbers here stay far below 2^63.
#![allow(clippy::cast_possible_wrap)]

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use cadet_api::{EventKind, FileInfo, RunInfo, RunParams, RunStatus};
use rusqlite::{Connection, OptionalExtension, params};

use crate::frames::source::FrameSource;

/// A failure of the store; the server logs it and answers 500.
#[derive(Debug, thiserror::Error)]
pub(crate) enum StoreError {
    #[error("database: {0}")]
    Sql(#[from] rusqlite::Error),
    #[error("{what}: {source}")]
    Io { what: String, source: std::io::Error },
    #[error("stored JSON is unreadable: {0}")]
    Json(#[from] serde_json::Error),
    #[error("the store is corrupt: {0}")]
    Corrupt(String),
    /// Another server holds the folder: its recovery would mark this
    /// one's live runs interrupted, and both would run a resumed one.
    #[error("another cadet serve is using the data directory {0}; stop it, or give this one another --data")]
    InUse(String),
}

type Result<T> = std::result::Result<T, StoreError>;

/// What [`Store::append_events`] did with a group of events.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Appended {
    Stored,
    /// The run no longer exists (deleted).
    Gone,
    /// A resumed run computed event `seq` otherwise than it was stored.
    Differs {
        seq: u64,
    },
}

/// An uploaded frame file of a run.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct StoredFrame {
    pub index: usize,
    /// The client's file name (for display and the frame id); never a path.
    pub name: String,
    pub bytes: u64,
    /// Where the file starts in the run's `frames.pack`; None for a run
    /// stored before packs (its frames are files of their own).
    pub offset: Option<u64>,
}

impl StoredFrame {
    /// What the API shows of it.
    pub(crate) fn info(&self) -> FileInfo {
        FileInfo { index: self.index, name: self.name.clone(), bytes: self.bytes }
    }
}

/// One stored event of a run's stream.
#[derive(Debug, Clone)]
pub(crate) struct StoredEvent {
    /// 1, 2, 3, ... within the run: the SSE `id:`.
    pub seq: u64,
    pub kind: EventKind,
    /// JSON text.
    pub data: String,
}

/// A new run and its frames, committed together.
#[derive(Debug)]
pub(crate) struct NewRun<'a> {
    pub id: &'a str,
    pub model: &'a str,
    /// The head file's SHA-256 (hex), so a resume can tell it is the same.
    pub model_sha256: &'a str,
    pub params: &'a RunParams,
    pub frames: &'a [StoredFrame],
    pub created_ms: i64,
}

const SCHEMA_VERSION: i64 = 3;

/// The database and the data directory.
#[derive(Debug)]
pub struct Store {
    dir: PathBuf,
    conn: Mutex<Connection>,
    /// An exclusive advisory lock on `dir` itself while the store is open
    /// (no lock file left behind; released when the process dies). None
    /// where a folder cannot be opened as a file (not on Linux).
    _lock: Option<std::fs::File>,
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> StoreError {
    let what = what.into();
    move |source| StoreError::Io { what, source }
}

impl Store {
    /// Opens (creating when new) the store in `dir`.
    pub(crate) fn open(dir: &Path) -> Result<Self> {
        for sub in ["", "uploads", "runs"] {
            let d = dir.join(sub);
            std::fs::create_dir_all(&d).map_err(io(format!("creating {}", d.display())))?;
        }
        // Before anything is read: recovery by a second server would mark
        // the first one's live runs interrupted.
        let lock = match std::fs::File::open(dir) {
            Ok(handle) => match handle.try_lock() {
                Ok(()) => Some(handle),
                Err(std::fs::TryLockError::WouldBlock) => return Err(StoreError::InUse(dir.display().to_string())),
                Err(std::fs::TryLockError::Error(_)) => None,
            },
            Err(_) => None,
        };
        let conn = Connection::open(dir.join("cadet.sqlite3"))?;
        // WAL: readers never block the writer; NORMAL sync is durable across
        // a process kill (the OS has every committed page), which is the
        // failure the server must survive.
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "NORMAL")?;
        conn.pragma_update(None, "foreign_keys", "ON")?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        let version: i64 = conn.pragma_query_value(None, "user_version", |r| r.get(0))?;
        if version == 0 {
            conn.execute_batch(
                "BEGIN;
                 CREATE TABLE runs (
                   seq        INTEGER PRIMARY KEY AUTOINCREMENT,
                   id         TEXT NOT NULL UNIQUE,
                   model      TEXT NOT NULL,
                   model_sha256 TEXT,
                   params     TEXT NOT NULL,
                   status     TEXT NOT NULL,
                   error      TEXT,
                   summary    TEXT,
                   created_ms INTEGER NOT NULL,
                   updated_ms INTEGER NOT NULL
                 );
                 CREATE TABLE frames (
                   run_id TEXT NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
                   idx    INTEGER NOT NULL,
                   name   TEXT NOT NULL,
                   bytes  INTEGER NOT NULL,
                   offset INTEGER,
                   PRIMARY KEY (run_id, idx)
                 );
                 CREATE TABLE events (
                   run_id TEXT NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
                   seq    INTEGER NOT NULL,
                   kind   TEXT NOT NULL,
                   data   TEXT NOT NULL,
                   PRIMARY KEY (run_id, seq)
                 );
                 PRAGMA user_version = 3;
                 COMMIT;",
            )?;
        } else if version == 1 || version == 2 {
            // Version 2 packs a run's frames into one file; version-1 runs
            // keep their per-frame files (offset NULL) and read as before.
            // Version 3 keeps the head's SHA-256; older runs have none (NULL)
            // and resume as before.
            let packs = if version == 1 { "ALTER TABLE frames ADD COLUMN offset INTEGER;" } else { "" };
            conn.execute_batch(&format!("BEGIN; {packs} ALTER TABLE runs ADD COLUMN model_sha256 TEXT; PRAGMA user_version = 3; COMMIT;"))?;
        } else if version != SCHEMA_VERSION {
            return Err(StoreError::Io {
                what: format!("{} has schema version {version}; this cadet knows {SCHEMA_VERSION}", dir.join("cadet.sqlite3").display()),
                source: std::io::Error::other("unknown schema"),
            });
        }
        Ok(Self { dir: dir.to_path_buf(), conn: Mutex::new(conn), _lock: lock })
    }

    fn conn(&self) -> std::sync::MutexGuard<'_, Connection> {
        // A panic while holding the lock cannot leave SQLite half-written
        // (its transactions roll back), so a poisoned lock is still usable.
        self.conn.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Where a run's uploaded frames live.
    pub(crate) fn upload_dir(&self, id: &str) -> PathBuf {
        self.dir.join("uploads").join(id)
    }

    /// The file that holds a run's uploaded frames, one after another.
    pub(crate) fn pack_path(&self, id: &str) -> PathBuf {
        self.upload_dir(id).join("frames.pack")
    }

    /// Where the auditor reads `frame` of run `id`: its range of the run's
    /// pack file (or its own file, for a version-1 run), named as the
    /// client named it.
    pub(crate) fn frame_source(&self, id: &str, frame: &StoredFrame) -> FrameSource {
        let name = PathBuf::from(&frame.name);
        match frame.offset {
            Some(offset) => FrameSource { path: self.pack_path(id), name, range: Some((offset, frame.bytes)) },
            None => FrameSource { path: self.upload_dir(id).join(format!("{:06}.safetensors", frame.index)), name, range: None },
        }
    }

    /// Where a run's report files (summary.md, figures) live.
    pub(crate) fn report_dir(&self, id: &str) -> PathBuf {
        self.dir.join("runs").join(id)
    }

    /// After a restart: every run that was queued or running is interrupted,
    /// and upload folders no run owns (a crash during an upload) are removed.
    pub(crate) fn recover(&self, now_ms: i64) -> Result<Vec<String>> {
        let conn = self.conn();
        let mut stmt = conn.prepare("SELECT id FROM runs WHERE status IN ('queued', 'running')")?;
        let interrupted: Vec<String> = stmt.query_map([], |r| r.get(0))?.collect::<rusqlite::Result<_>>()?;
        drop(stmt);
        conn.execute("UPDATE runs SET status = 'interrupted', updated_ms = ?1 WHERE status IN ('queued', 'running')", params![now_ms])?;
        let known: std::collections::HashSet<String> =
            conn.prepare("SELECT id FROM runs")?.query_map([], |r| r.get(0))?.collect::<rusqlite::Result<_>>()?;
        drop(conn);
        for sub in ["uploads", "runs"] {
            let d = self.dir.join(sub);
            let entries = std::fs::read_dir(&d).map_err(io(format!("reading {}", d.display())))?;
            for entry in entries.flatten() {
                let name = entry.file_name().to_string_lossy().into_owned();
                if !known.contains(&name) {
                    let _ = std::fs::remove_dir_all(entry.path());
                }
            }
        }
        Ok(interrupted)
    }

    /// Commits a new queued run whose frame files are already in place.
    pub(crate) fn insert_run(&self, run: &NewRun<'_>) -> Result<()> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        tx.execute(
            "INSERT INTO runs (id, model, model_sha256, params, status, created_ms, updated_ms) VALUES (?1, ?2, ?3, ?4, 'queued', ?5, ?5)",
            params![run.id, run.model, run.model_sha256, serde_json::to_string(run.params)?, run.created_ms],
        )?;
        {
            let mut insert = tx.prepare("INSERT INTO frames (run_id, idx, name, bytes, offset) VALUES (?1, ?2, ?3, ?4, ?5)")?;
            for f in run.frames {
                insert.execute(params![run.id, f.index as i64, f.name, f.bytes as i64, f.offset.map(|o| o as i64)])?;
            }
        }
        tx.commit()?;
        Ok(())
    }

    /// Moves run `id` from interrupted to queued, and says whether it did
    /// (false: unknown, or no longer interrupted). One statement, so two
    /// callers at once cannot both succeed.
    pub(crate) fn requeue_interrupted(&self, id: &str, now_ms: i64) -> Result<bool> {
        let n = self
            .conn()
            .execute("UPDATE runs SET status = 'queued', updated_ms = ?2 WHERE id = ?1 AND status = 'interrupted'", params![id, now_ms])?;
        Ok(n == 1)
    }

    pub(crate) fn set_status(&self, id: &str, status: RunStatus, now_ms: i64) -> Result<bool> {
        let n = self.conn().execute("UPDATE runs SET status = ?2, updated_ms = ?3 WHERE id = ?1", params![id, status.name(), now_ms])?;
        Ok(n == 1)
    }

    /// Appends events in one transaction. On a resumed run the first events
    /// are recomputed: a `seq` already stored is kept as it was (the stream
    /// a client saw), and must be the event computed again; where it is not
    /// (the stored upload changed), nothing of the group is kept.
    pub(crate) fn append_events(&self, id: &str, events: &[StoredEvent]) -> Result<Appended> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        {
            let mut insert = tx.prepare_cached("INSERT OR IGNORE INTO events (run_id, seq, kind, data) VALUES (?1, ?2, ?3, ?4)")?;
            let mut stored = tx.prepare_cached("SELECT kind, data FROM events WHERE run_id = ?1 AND seq = ?2")?;
            for e in events {
                match insert.execute(params![id, e.seq as i64, e.kind.name(), e.data]) {
                    Ok(1) => {}
                    Ok(_) => {
                        let (kind, data): (String, String) = stored.query_row(params![id, e.seq as i64], |r| Ok((r.get(0)?, r.get(1)?)))?;
                        if kind != e.kind.name() || data != e.data {
                            return Ok(Appended::Differs { seq: e.seq });
                        }
                    }
                    Err(rusqlite::Error::SqliteFailure(f, _)) if f.code == rusqlite::ErrorCode::ConstraintViolation => {
                        return Ok(Appended::Gone);
                    }
                    Err(e) => return Err(e.into()),
                }
            }
        }
        tx.commit()?;
        Ok(Appended::Stored)
    }

    /// [`Store::append_events`] for one event.
    #[cfg(test)]
    pub(crate) fn append_event(&self, id: &str, seq: u64, kind: EventKind, data: &str) -> Result<Appended> {
        self.append_events(id, &[StoredEvent { seq, kind, data: data.to_string() }])
    }

    /// The last stored event's `seq` (0 for none).
    pub(crate) fn last_seq(&self, id: &str) -> Result<u64> {
        last_seq_in(&self.conn(), id)
    }

    /// The final event and the final status in one transaction, so a run is
    /// never `done` without its summary, nor has a summary and is `running`.
    /// A failure's event comes right after every stored one (`seq` is the
    /// summary's): a resumed run that fails early (its head cannot be
    /// loaded) keeps the stream it had. Returns the final event's `seq`.
    pub(crate) fn finish(&self, id: &str, seq: u64, outcome: &Finish<'_>, now_ms: i64) -> Result<u64> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        let last = last_seq_in(&tx, id)?;
        let seq = match outcome {
            // A summary replaces nothing: the run's events end where it is.
            Finish::Done { .. } => seq,
            // Right after the last stored event: events a stopped writer did
            // not store (a resumed run that diverged, a store error) were never
            // in the stream.
            Finish::Failed { .. } => last + 1,
        };
        match outcome {
            Finish::Done { summary } => {
                tx.execute(
                    "INSERT OR REPLACE INTO events (run_id, seq, kind, data) VALUES (?1, ?2, 'summary', ?3)",
                    params![id, seq as i64, summary],
                )?;
                tx.execute(
                    "UPDATE runs SET status = 'done', summary = ?2, error = NULL, updated_ms = ?3 WHERE id = ?1",
                    params![id, summary, now_ms],
                )?;
            }
            Finish::Failed { event, message } => {
                tx.execute(
                    "INSERT OR REPLACE INTO events (run_id, seq, kind, data) VALUES (?1, ?2, 'error', ?3)",
                    params![id, seq as i64, event],
                )?;
                tx.execute("UPDATE runs SET status = 'failed', error = ?2, updated_ms = ?3 WHERE id = ?1", params![id, message, now_ms])?;
            }
        }
        tx.commit()?;
        Ok(seq)
    }

    pub(crate) fn run(&self, id: &str) -> Result<Option<RunInfo>> {
        let conn = self.conn();
        let info = conn
            .query_row(
                "SELECT id, model, params, status, error, summary, created_ms, updated_ms,
                        (SELECT COUNT(*) FROM frames WHERE run_id = runs.id),
                        (SELECT COUNT(*) FROM events WHERE run_id = runs.id)
                 FROM runs WHERE id = ?1",
                params![id],
                row_to_info,
            )
            .optional()?;
        info.map(finish_info).transpose()
    }

    /// Every run, newest first.
    pub(crate) fn runs(&self) -> Result<Vec<RunInfo>> {
        let conn = self.conn();
        let mut stmt = conn.prepare(
            "SELECT id, model, params, status, error, NULL, created_ms, updated_ms,
                    (SELECT COUNT(*) FROM frames WHERE run_id = runs.id),
                    (SELECT COUNT(*) FROM events WHERE run_id = runs.id)
             FROM runs ORDER BY seq DESC",
        )?;
        let rows = stmt.query_map([], row_to_info)?.collect::<rusqlite::Result<Vec<_>>>()?;
        rows.into_iter().map(finish_info).collect()
    }

    pub(crate) fn frames(&self, id: &str) -> Result<Vec<StoredFrame>> {
        let conn = self.conn();
        let mut stmt = conn.prepare("SELECT idx, name, bytes, offset FROM frames WHERE run_id = ?1 ORDER BY idx")?;
        let rows = stmt.query_map(params![id], |r| {
            Ok(StoredFrame {
                index: r.get::<_, i64>(0)? as usize,
                name: r.get(1)?,
                bytes: r.get::<_, i64>(2)? as u64,
                offset: r.get::<_, Option<i64>>(3)?.map(|o| o as u64),
            })
        })?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }

    /// Up to `limit` events after `after` (0: from the start).
    pub(crate) fn events_after(&self, id: &str, after: u64, limit: usize) -> Result<Vec<StoredEvent>> {
        let conn = self.conn();
        let mut stmt = conn.prepare_cached("SELECT seq, kind, data FROM events WHERE run_id = ?1 AND seq > ?2 ORDER BY seq LIMIT ?3")?;
        // Ids past i64::MAX cannot exist: after one, nothing follows.
        let rows = stmt.query_map(params![id, i64::try_from(after).unwrap_or(i64::MAX), limit as i64], |r| {
            Ok((r.get::<_, i64>(0)? as u64, r.get::<_, String>(1)?, r.get::<_, String>(2)?))
        })?;
        rows.map(|row| {
            let (seq, kind, data) = row?;
            let kind =
                EventKind::from_name(&kind).ok_or_else(|| StoreError::Corrupt(format!("event {seq} of run {id} has kind {kind:?}")))?;
            Ok(StoredEvent { seq, kind, data })
        })
        .collect()
    }

    /// The SHA-256 of the head run `id` was audited with (None: unknown
    /// run, or one stored before version 3 kept it).
    pub(crate) fn model_sha256(&self, id: &str) -> Result<Option<String>> {
        let conn = self.conn();
        let sha: Option<Option<String>> =
            conn.query_row("SELECT model_sha256 FROM runs WHERE id = ?1", params![id], |r| r.get(0)).optional()?;
        Ok(sha.flatten())
    }

    pub(crate) fn status(&self, id: &str) -> Result<Option<RunStatus>> {
        let conn = self.conn();
        let s: Option<String> = conn.query_row("SELECT status FROM runs WHERE id = ?1", params![id], |r| r.get(0)).optional()?;
        Ok(s.as_deref().map(parse_status))
    }

    /// Deletes a run's rows, then its files. Returns false when unknown.
    pub(crate) fn delete(&self, id: &str) -> Result<bool> {
        let n = self.conn().execute("DELETE FROM runs WHERE id = ?1", params![id])?;
        for d in [self.upload_dir(id), self.report_dir(id)] {
            if d.exists() {
                std::fs::remove_dir_all(&d).map_err(io(format!("removing {}", d.display())))?;
            }
        }
        Ok(n == 1)
    }
}

/// How a run ended, for [`Store::finish`].
#[derive(Debug)]
pub(crate) enum Finish<'a> {
    /// `summary` is the summary.json text.
    Done { summary: &'a str },
    /// `event` is the `error` event's JSON; `message` what the run shows.
    Failed { event: &'a str, message: &'a str },
}

/// A stored status; one this server does not know reads as interrupted
/// (resumable), as a run left by a crash does.
fn parse_status(text: &str) -> RunStatus {
    RunStatus::from_name(text).unwrap_or(RunStatus::Interrupted)
}

type InfoRow = (String, String, String, String, Option<String>, Option<String>, i64, i64, i64, i64);

fn row_to_info(r: &rusqlite::Row<'_>) -> rusqlite::Result<InfoRow> {
    Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?, r.get(5)?, r.get(6)?, r.get(7)?, r.get(8)?, r.get(9)?))
}

/// Run `id`'s last stored event's `seq` (0 for none), read on `conn` (a
/// transaction reads its own view).
fn last_seq_in(conn: &rusqlite::Connection, id: &str) -> Result<u64> {
    let last: Option<i64> = conn.query_row("SELECT MAX(seq) FROM events WHERE run_id = ?1", params![id], |r| r.get(0))?;
    Ok(last.map_or(0, |s| s as u64))
}

fn finish_info(row: InfoRow) -> Result<RunInfo> {
    let (id, model, params, status, error, summary, created_ms, updated_ms, frames, events) = row;
    Ok(RunInfo {
        id,
        status: parse_status(&status),
        model,
        params: serde_json::from_str(&params)?,
        frames: frames as usize,
        created_ms,
        updated_ms,
        error,
        summary: summary.as_deref().map(serde_json::from_str).transpose()?,
        events: events as u64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use cadet_core::AuditParams;
    use cadet_core::method::pipeline::SummaryAccumulator;

    fn temp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("cadet-store-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn events_replay_in_order_and_resumed_events_keep_the_first_copy() {
        let dir = temp("events");
        let store = Store::open(&dir).unwrap();
        let frames = [StoredFrame { index: 0, name: "a.safetensors".into(), bytes: 10, offset: Some(0) }];
        store
            .insert_run(&NewRun { id: "r1", model: "m", model_sha256: "00", params: &RunParams::default(), frames: &frames, created_ms: 1 })
            .unwrap();
        assert_eq!(store.append_event("r1", 1, EventKind::Progress, "{\"done\":0}").unwrap(), Appended::Stored);
        assert_eq!(store.append_event("r1", 2, EventKind::Frame, "{\"a\":1}").unwrap(), Appended::Stored);
        // Computed again on a resume: the same event is kept as it was.
        assert_eq!(store.append_event("r1", 2, EventKind::Frame, "{\"a\":1}").unwrap(), Appended::Stored);
        // Another event where one is stored (the upload changed): refused, with what came with it.
        let changed = [
            StoredEvent { seq: 2, kind: EventKind::Frame, data: "{\"a\":2}".into() },
            StoredEvent { seq: 3, kind: EventKind::Frame, data: "{}".into() },
        ];
        assert_eq!(store.append_events("r1", &changed).unwrap(), Appended::Differs { seq: 2 });
        let events = store.events_after("r1", 0, 10).unwrap();
        assert_eq!(events.iter().map(|e| e.seq).collect::<Vec<_>>(), [1, 2]);
        assert_eq!(events[1].data, "{\"a\":1}");
        assert_eq!(store.events_after("r1", 1, 10).unwrap().len(), 1);
        assert_eq!((store.last_seq("r1").unwrap(), store.last_seq("nope").unwrap()), (2, 0));
        // An unknown run: the foreign key refuses the event.
        assert_eq!(store.append_event("nope", 1, EventKind::Progress, "{}").unwrap(), Appended::Gone);
        let summary =
            SummaryAccumulator::new(AuditParams::default(), cadet_core::MinScore::ALL, cadet_core::method::stability::StabilityMode::Class)
                .finish();
        store.finish("r1", 3, &Finish::Done { summary: &serde_json::to_string(&summary).unwrap() }, 5).unwrap();
        let info = store.run("r1").unwrap().unwrap();
        assert_eq!(info.status, RunStatus::Done);
        assert_eq!(info.summary, Some(summary));
        assert_eq!((info.frames, info.events), (1, 3));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_version_1_store_is_migrated_and_its_runs_read_their_own_frame_files() {
        let dir = temp("migrate");
        std::fs::create_dir_all(&dir).unwrap();
        {
            // The schema as version 1 created it, with one run of two frames.
            let conn = Connection::open(dir.join("cadet.sqlite3")).unwrap();
            conn.execute_batch(
                "CREATE TABLE runs (seq INTEGER PRIMARY KEY AUTOINCREMENT, id TEXT NOT NULL UNIQUE, model TEXT NOT NULL,
                   params TEXT NOT NULL, status TEXT NOT NULL, error TEXT, summary TEXT, created_ms INTEGER NOT NULL, updated_ms INTEGER NOT NULL);
                 CREATE TABLE frames (run_id TEXT NOT NULL REFERENCES runs(id) ON DELETE CASCADE, idx INTEGER NOT NULL,
                   name TEXT NOT NULL, bytes INTEGER NOT NULL, PRIMARY KEY (run_id, idx));
                 CREATE TABLE events (run_id TEXT NOT NULL REFERENCES runs(id) ON DELETE CASCADE, seq INTEGER NOT NULL,
                   kind TEXT NOT NULL, data TEXT NOT NULL, PRIMARY KEY (run_id, seq));
                 INSERT INTO runs (id, model, params, status, created_ms, updated_ms) VALUES ('old', 'm', '{}', 'done', 1, 1);
                 INSERT INTO frames VALUES ('old', 0, 'a.safetensors', 10), ('old', 1, 'b.safetensors', 12);
                 PRAGMA user_version = 1;",
            )
            .unwrap();
        }
        let store = Store::open(&dir).unwrap();
        let frames = store.frames("old").unwrap();
        assert_eq!(frames.iter().map(|f| (f.index, f.offset)).collect::<Vec<_>>(), [(0, None), (1, None)]);
        let old = store.frame_source("old", &frames[1]);
        assert_eq!((old.path, old.range), (store.upload_dir("old").join("000001.safetensors"), None));
        // New runs are packed.
        let packed = [
            StoredFrame { index: 0, name: "a.safetensors".into(), bytes: 10, offset: Some(0) },
            StoredFrame { index: 1, name: "b.safetensors".into(), bytes: 12, offset: Some(10) },
        ];
        store
            .insert_run(&NewRun {
                id: "new",
                model: "m",
                model_sha256: "00",
                params: &RunParams::default(),
                frames: &packed,
                created_ms: 2,
            })
            .unwrap();
        let frames = store.frames("new").unwrap();
        let new = store.frame_source("new", &frames[1]);
        assert_eq!((new.path, new.range, new.name), (store.pack_path("new"), Some((10, 12)), PathBuf::from("b.safetensors")));
        // The old run has no head digest, the new one keeps its own.
        assert_eq!((store.model_sha256("old").unwrap(), store.model_sha256("new").unwrap()), (None, Some("00".to_string())));
        drop(store);
        // Opening again leaves version 3 as it is.
        assert_eq!(Store::open(&dir).unwrap().frames("old").unwrap().len(), 2);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_second_store_on_one_folder_is_refused_until_the_first_closes() {
        let dir = temp("in-use");
        let first = Store::open(&dir).unwrap();
        let Err(err) = Store::open(&dir) else { panic!("a second store on the folder is refused") };
        assert!(matches!(err, StoreError::InUse(_)), "{err}");
        assert!(err.to_string().contains("another cadet serve is using the data directory"), "{err}");
        drop(first);
        assert!(Store::open(&dir).is_ok(), "the folder is free again once the first store closes");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_restart_interrupts_unfinished_runs_and_removes_orphan_uploads() {
        let dir = temp("recover");
        {
            let store = Store::open(&dir).unwrap();
            for (id, status) in [("done1", RunStatus::Done), ("run1", RunStatus::Running), ("q1", RunStatus::Queued)] {
                store
                    .insert_run(&NewRun { id, model: "m", model_sha256: "00", params: &RunParams::default(), frames: &[], created_ms: 1 })
                    .unwrap();
                store.set_status(id, status, 2).unwrap();
            }
            std::fs::create_dir_all(store.upload_dir("orphan")).unwrap();
        }
        let store = Store::open(&dir).unwrap();
        let mut interrupted = store.recover(3).unwrap();
        interrupted.sort();
        assert_eq!(interrupted, ["q1", "run1"]);
        assert_eq!(store.status("done1").unwrap(), Some(RunStatus::Done));
        assert_eq!(store.status("run1").unwrap(), Some(RunStatus::Interrupted));
        assert!(!store.upload_dir("orphan").exists());
        assert_eq!(store.runs().unwrap().iter().map(|r| r.id.as_str()).collect::<Vec<_>>(), ["q1", "run1", "done1"]);
        assert!(store.delete("q1").unwrap());
        assert!(!store.delete("q1").unwrap());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
