//! The planning heads a server offers: the `*.onnx` files of `--models DIR`,
//! each checked against the head contract when first seen (and again when
//! the file changes). Clients choose a head by name only; a name is looked
//! up in this list, never joined onto a path, so no request can reach a
//! file outside the directory.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::SystemTime;

use cadet_api::ModelInfo;

use super::error::{ApiError, clip};
use crate::engine::{LoadError, OnnxPlanner};
use crate::settings::EngineSettings;

/// A head that loaded and fits the contract, with its idle sessions.
#[derive(Debug)]
pub struct Model {
    pub info: ModelInfo,
    pub path: PathBuf,
    /// The file's SHA-256 (hex) when it was loaded: what a run records, so
    /// a resume after the file changed is refused rather than audited with
    /// two heads.
    pub sha256: String,
    /// The session that checks uploads against the contract.
    pub checker: OnnxPlanner,
    idle: Mutex<Vec<OnnxPlanner>>,
    stamp: Stamp,
}

/// A model file's modification time and size: a change means reload.
type Stamp = (SystemTime, u64);

/// Why a run gets no sessions.
#[derive(Debug, thiserror::Error)]
pub enum CheckoutError {
    /// The file is not the head this model was loaded from: its new
    /// sessions would plan with another head than its idle ones and than
    /// the SHA-256 the run records.
    #[error("model file {path} changed since it was loaded (SHA-256 {then} then, {now} now)")]
    Changed { path: String, then: String, now: String },
    #[error(transparent)]
    Load(#[from] LoadError),
    /// The file could not be read for its digest.
    #[error(transparent)]
    Read(#[from] anyhow::Error),
}

impl Model {
    /// `count` sessions for a run: idle ones first, new ones for the rest,
    /// each loaded from the file only while it still is this head.
    pub fn checkout(&self, count: usize, engine: &EngineSettings) -> Result<Vec<OnnxPlanner>, CheckoutError> {
        let mut out: Vec<OnnxPlanner> = {
            let mut idle = self.idle.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            let keep = idle.len().saturating_sub(count);
            idle.split_off(keep)
        };
        if out.len() >= count.max(1) {
            return Ok(out);
        }
        self.unchanged()?;
        while out.len() < count.max(1) {
            out.push(OnnxPlanner::load(&self.path, engine)?);
        }
        // Read again after the loads: a file replaced while they ran.
        self.unchanged()?;
        Ok(out)
    }

    fn unchanged(&self) -> Result<(), CheckoutError> {
        let now = file_sha256(&self.path)?;
        if now == self.sha256 {
            return Ok(());
        }
        self.idle.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clear();
        Err(CheckoutError::Changed {
            path: self.path.display().to_string(),
            then: self.sha256[..12].to_string(),
            now: now[..12].to_string(),
        })
    }

    /// Sessions back after a run, for the next one.
    pub fn checkin(&self, planners: Vec<OnnxPlanner>) {
        self.idle.lock().unwrap_or_else(std::sync::PoisonError::into_inner).extend(planners);
    }
}

/// A file's SHA-256 as lowercase hex, read in blocks.
fn file_sha256(path: &std::path::Path) -> anyhow::Result<String> {
    use sha2::{Digest, Sha256};
    use std::io::Read;
    let mut file = std::fs::File::open(path).map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
    let mut hasher = Sha256::new();
    let mut block = vec![0; 1 << 16];
    loop {
        let n = file.read(&mut block).map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?;
        if n == 0 {
            break;
        }
        hasher.update(&block[..n]);
    }
    Ok(hasher.finalize().iter().fold(String::with_capacity(64), |mut hex, b| {
        use std::fmt::Write;
        let _ = write!(hex, "{b:02x}");
        hex
    }))
}

/// Why a name gives no model.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Lookup {
    /// Not a name a model file can have (path separators, `..`, odd characters).
    Invalid,
    /// A fine name that is not in the directory; with the names that are.
    Unknown(Vec<String>),
    /// The file exists but does not load or fit the contract.
    Rejected(String),
}

/// Whether a client-supplied name could be a model name at all: letters,
/// digits, `.`, `_`, `-`, not starting with a dot, at most 128 bytes.
pub fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 128
        && !name.starts_with('.')
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

/// The models directories, scanned on demand. A name found in several is
/// the first directory's head.
#[derive(Debug)]
pub struct Catalog {
    dirs: Vec<PathBuf>,
    engine: EngineSettings,
    loaded: Mutex<BTreeMap<String, Arc<Model>>>,
    /// Heads that failed to load, with why, until their file changes.
    rejected: Mutex<BTreeMap<String, (Stamp, String)>>,
    /// `.onnx` files not offered for their name or kind, each logged once.
    skipped: Mutex<std::collections::BTreeSet<PathBuf>>,
}

impl Catalog {
    pub fn new(dirs: Vec<PathBuf>, engine: EngineSettings) -> Self {
        Self { dirs, engine, loaded: Mutex::default(), rejected: Mutex::default(), skipped: Mutex::default() }
    }

    pub fn dirs(&self) -> &[PathBuf] {
        &self.dirs
    }

    pub fn engine(&self) -> &EngineSettings {
        &self.engine
    }

    /// Says once (scans repeat on every listing) why a `.onnx` file is not offered.
    fn skip(&self, path: &std::path::Path, why: &str) {
        if self.skipped.lock().unwrap_or_else(std::sync::PoisonError::into_inner).insert(path.to_path_buf()) {
            eprintln!("cadet serve: {} is not offered: {why}", path.display());
        }
    }

    /// Rescans the directory (loading new or changed heads; this blocks) and
    /// returns the heads that fit, by name.
    pub fn scan(&self) -> Vec<ModelInfo> {
        let mut found: BTreeMap<String, (PathBuf, (SystemTime, u64))> = BTreeMap::new();
        for dir in &self.dirs {
            let Ok(entries) = std::fs::read_dir(dir) else { continue };
            // Each directory in a sorted order, so the same files give the same catalogue.
            let mut entries: Vec<_> = entries.flatten().collect();
            entries.sort_by_key(std::fs::DirEntry::file_name);
            for entry in entries {
                let path = entry.path();
                if path.extension().is_none_or(|e| !e.eq_ignore_ascii_case("onnx")) {
                    continue;
                }
                let Some(name) = path.file_stem().and_then(|s| s.to_str()).filter(|n| valid_name(n)).map(str::to_string) else {
                    self.skip(&path, "its name (the file name without .onnx) is a model's name in the API: letters, digits, '.', '_' and '-', at most 128, not starting with '.'");
                    continue;
                };
                if found.contains_key(&name) {
                    continue; // an earlier directory's head of that name
                }
                // Through a symbolic link: a linked head is offered as `cadet audit --model` takes it.
                match std::fs::metadata(&path) {
                    Ok(meta) if meta.is_file() => {
                        found.insert(name, (path, (meta.modified().unwrap_or(SystemTime::UNIX_EPOCH), meta.len())));
                    }
                    Ok(_) => self.skip(&path, "it is not a regular file"),
                    Err(e) => self.skip(&path, &format!("it cannot be read ({e})")),
                }
            }
        }
        let mut loaded = self.loaded.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let mut rejected = self.rejected.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        loaded.retain(|name, m| found.get(name).is_some_and(|(_, stamp)| *stamp == m.stamp));
        rejected.retain(|name, (stamp, _)| found.get(name).is_some_and(|(_, s)| s == stamp));
        for (name, (path, stamp)) in found {
            if loaded.contains_key(&name) || rejected.contains_key(&name) {
                continue;
            }
            match OnnxPlanner::load(&path, &self.engine).map_err(anyhow::Error::from).and_then(|checker| Ok((checker, file_sha256(&path)?)))
            {
                Ok((checker, sha256)) => {
                    let info = ModelInfo {
                        name: name.clone(),
                        inputs: checker.contract.inputs.clone(),
                        outputs: checker.contract.outputs.clone(),
                        plan_format: checker.contract.plan_format,
                        plan_is_delta: checker.contract.plan_is_delta,
                        agents: checker.contract.fixed_agents,
                        query_dim: cadet_core::planner::Planner::query_dim(&checker),
                        bytes: stamp.1,
                    };
                    loaded.insert(name, Arc::new(Model { info, path, sha256, checker, idle: Mutex::default(), stamp }));
                }
                Err(e) => {
                    eprintln!("cadet serve: model `{name}` ({}) is not offered: {e:#}", path.display());
                    rejected.insert(name, (stamp, format!("{e:#}")));
                }
            }
        }
        loaded.values().map(|m| m.info.clone()).collect()
    }

    /// The model called `name` as its file is now (rescanned first, so a
    /// file changed since it was loaded is loaded again), or the API's error.
    pub fn find_current(&self, name: &str) -> Result<Arc<Model>, ApiError> {
        self.scan();
        let model = self.find(name)?;
        // The stamp misses a file replaced with one of the same size and
        // time (`cp -p`, normalised timestamps): the digest does not.
        if file_sha256(&model.path).is_ok_and(|now| now == model.sha256) {
            return Ok(model);
        }
        self.loaded.lock().unwrap_or_else(std::sync::PoisonError::into_inner).remove(name);
        self.scan();
        self.find(name)
    }

    /// The model called `name`, or the API's error saying why there is none.
    pub fn find(&self, name: &str) -> Result<Arc<Model>, ApiError> {
        self.get(name).map_err(|why| match why {
            Lookup::Invalid => ApiError::InvalidModelName(format!(
                "`{}` is not a model name (letters, digits, `.`, `_`, `-`; see GET /api/models)",
                clip(name, 60)
            )),
            Lookup::Unknown(_) if self.dirs.is_empty() => {
                ApiError::UnknownModel("this server offers no models: start it with --models DIR".into())
            }
            Lookup::Unknown(names) => ApiError::UnknownModel(format!(
                "no model `{name}`; this server offers: {}",
                if names.is_empty() { "none".into() } else { names.join(", ") }
            )),
            Lookup::Rejected(why) => {
                eprintln!("cadet serve: model `{name}` was requested but is not offered: {why}");
                ApiError::UnknownModel(format!("model `{name}` does not fit the head contract and is not offered; the server log says why"))
            }
        })
    }

    /// The model called `name`, rescanning when it is not known yet.
    fn get(&self, name: &str) -> Result<Arc<Model>, Lookup> {
        if !valid_name(name) {
            return Err(Lookup::Invalid);
        }
        let cached = self.loaded.lock().unwrap_or_else(std::sync::PoisonError::into_inner).get(name).cloned();
        if let Some(m) = cached {
            return Ok(m);
        }
        let names: Vec<String> = self.scan().into_iter().map(|m| m.name).collect();
        if let Some(m) = self.loaded.lock().unwrap_or_else(std::sync::PoisonError::into_inner).get(name).cloned() {
            return Ok(m);
        }
        if let Some((_, why)) = self.rejected.lock().unwrap_or_else(std::sync::PoisonError::into_inner).get(name) {
            return Err(Lookup::Rejected(why.clone()));
        }
        Err(Lookup::Unknown(names))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::settings::Device;

    #[test]
    fn sessions_are_never_loaded_from_a_file_that_is_no_longer_the_head() {
        let dir = std::env::temp_dir().join(format!("cadet-models-swap-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let fixtures = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures");
        std::fs::copy(fixtures.join("planted_head.onnx"), dir.join("h.onnx")).unwrap();
        let engine = EngineSettings { ort_library: None, intra_threads: 1, device: Device::Cpu };
        let catalog = Catalog::new(vec![dir.clone()], engine.clone());
        let model = catalog.find("h").unwrap();
        model.checkin(model.checkout(2, &engine).unwrap());
        std::fs::copy(fixtures.join("boxes_head.onnx"), dir.join("h.onnx")).unwrap();
        // Two idle sessions are the recorded head: a run of two gets them.
        let two = model.checkout(2, &engine).unwrap();
        // A third would come from the file, now another head: refused.
        let err = model.checkout(1, &engine).unwrap_err();
        assert!(matches!(err, CheckoutError::Changed { .. }), "{err}");
        assert!(err.to_string().contains("changed since it was loaded"), "{err}");
        // The directory as it is now gives the new head.
        let now = catalog.find_current("h").unwrap();
        assert_ne!(now.sha256, model.sha256);
        assert_eq!(
            now.info.inputs.iter().map(|p| p.name.as_str()).collect::<Vec<_>>(),
            ["agent_padding_mask", "agent_boxes", "ego_velocity"]
        );
        drop(two);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_head_replaced_by_one_of_the_same_size_and_time_is_loaded_again() {
        let dir = std::env::temp_dir().join(format!("cadet-models-same-stamp-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let head = dir.join("h.onnx");
        let bytes = std::fs::read(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/planted_head.onnx")).unwrap();
        std::fs::write(&head, &bytes).unwrap();
        let engine = EngineSettings { ort_library: None, intra_threads: 1, device: Device::Cpu };
        let catalog = Catalog::new(vec![dir.clone()], engine);
        let first = catalog.find_current("h").unwrap();
        let time = std::fs::metadata(&head).unwrap().modified().unwrap();
        // Another head of the same size: one byte of its producer's name differs.
        let at = bytes.windows(7).position(|w| w == b"fixture").unwrap();
        let mut other = bytes.clone();
        other[at] = b'F';
        std::fs::write(&head, &other).unwrap();
        std::fs::File::options().write(true).open(&head).unwrap().set_modified(time).unwrap();
        let now = catalog.find_current("h").unwrap();
        assert_ne!(now.sha256, first.sha256, "the same stamp, another file");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_linked_head_and_an_upper_case_extension_are_offered_and_a_bad_name_is_skipped() {
        let dir = std::env::temp_dir().join(format!("cadet-models-links-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("folder.onnx")).unwrap();
        let planted = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/planted_head.onnx").canonicalize().unwrap();
        std::os::unix::fs::symlink(&planted, dir.join("linked.onnx")).unwrap();
        std::fs::copy(&planted, dir.join("UPPER.ONNX")).unwrap();
        std::fs::copy(&planted, dir.join("with space.onnx")).unwrap();
        let engine = EngineSettings { ort_library: None, intra_threads: 1, device: Device::Cpu };
        let catalog = Catalog::new(vec![dir.clone()], engine);
        let names: Vec<String> = catalog.scan().into_iter().map(|m| m.name).collect();
        assert_eq!(names, ["UPPER", "linked"]);
        let skipped = catalog.skipped.lock().unwrap().clone();
        assert_eq!(skipped.into_iter().collect::<Vec<_>>(), [dir.join("folder.onnx"), dir.join("with space.onnx")]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn names_that_could_reach_outside_the_directory_are_invalid() {
        for bad in ["", "..", "../etc/passwd", "a/b", "a\\b", ".hidden", "x\0y", "héad", "a b", &"x".repeat(129)] {
            assert!(!valid_name(bad), "{bad:?} should be invalid");
        }
        for good in ["planted_head", "sparsedrive-v2.1", "A0"] {
            assert!(valid_name(good), "{good:?} should be valid");
        }
    }
}
