//! A file written whole or not at all, the one way every output file of
//! the binary is written: a hidden temporary file beside it
//! (`.NAME.tmp`, so a folder scan for `*.safetensors` or a reader of
//! `NAME` never sees it half-written), then renamed into place. On any
//! failure the temporary file is removed and a file already at `path` is
//! left as it was.

use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` atomically (see the module docs).
pub(crate) fn write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = temporary(path);
    let result = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Writes every `(path, bytes)` of `files` whole, and none of them unless
/// all can be: each goes to its temporary file first, and only when every
/// temporary is written (and no target is a folder, onto which a rename
/// fails) are they renamed into place. A failure before the renames
/// removes the temporaries and leaves every file already there as it was;
/// the error names the path it failed at.
pub(crate) fn write_all(files: &[(PathBuf, Vec<u8>)]) -> Result<(), (PathBuf, std::io::Error)> {
    write_all_staged(&[], files)
}

/// [`write_all`] with some files of the set already written to their
/// temporaries by their writer (`staged`: `(temporary, path)`, a file
/// streamed as it was made): renamed into place first, with the others or
/// not at all. A staged temporary that is not renamed is its writer's to
/// remove.
pub(crate) fn write_all_staged(staged: &[(PathBuf, PathBuf)], files: &[(PathBuf, Vec<u8>)]) -> Result<(), (PathBuf, std::io::Error)> {
    let targets = staged.iter().map(|(_, path)| path).chain(files.iter().map(|(path, _)| path));
    for path in targets {
        if path.is_dir() {
            return Err((path.clone(), std::io::Error::new(std::io::ErrorKind::IsADirectory, "a folder is in the way of this file")));
        }
    }
    let mut written: Vec<PathBuf> = Vec::with_capacity(files.len());
    let discard = |written: &[PathBuf]| {
        for tmp in written {
            let _ = std::fs::remove_file(tmp);
        }
    };
    for (path, bytes) in files {
        let tmp = temporary(path);
        if let Err(e) = std::fs::write(&tmp, bytes) {
            let _ = std::fs::remove_file(&tmp);
            discard(&written);
            return Err((path.clone(), e));
        }
        written.push(tmp);
    }
    let renames = staged.iter().map(|(tmp, path)| (tmp, path)).chain(written.iter().zip(files.iter().map(|(path, _)| path)));
    for (k, (tmp, path)) in renames.enumerate() {
        if let Err(e) = std::fs::rename(tmp, path) {
            // The files' temporaries not yet in place; a staged one is its writer's.
            discard(&written[k.saturating_sub(staged.len())..]);
            return Err((path.clone(), e));
        }
    }
    Ok(())
}

/// The hidden temporary file beside `path`: its own per target name, so
/// two writers of two files in one folder never share one.
fn temporary(path: &Path) -> PathBuf {
    let name = path.file_name().map_or_else(|| String::from("output"), |n| n.to_string_lossy().into_owned());
    path.with_file_name(format!(".{name}.tmp"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary() {
        let dir = std::env::temp_dir().join(format!("cadet-atomic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.safetensors");
        write(&path, b"first").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"first");
        write(&path, b"second").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        // A rename onto a folder fails: the folder and nothing else remain.
        let folder = dir.join("taken");
        std::fs::create_dir_all(folder.join("inside")).unwrap();
        assert!(write(&folder, b"x").is_err());
        assert!(folder.join("inside").is_dir());
        let mut left: Vec<String> =
            std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        left.sort();
        assert_eq!(left, ["a.safetensors", "taken"], "no temporary file is left");
        assert_ne!(temporary(&dir.join("a.x")), temporary(&dir.join("a.y")));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_set_is_written_whole_or_not_at_all() {
        let dir = std::env::temp_dir().join(format!("cadet-atomic-set-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let files = |text: &str| -> Vec<(PathBuf, Vec<u8>)> {
            ["a.md", "b.json", "c.csv"].iter().map(|n| (dir.join(n), text.as_bytes().to_vec())).collect()
        };
        write_all(&files("old")).unwrap();
        // A folder in the way of the last file: the error names it, and the
        // first two keep the earlier run's contents.
        std::fs::remove_file(dir.join("c.csv")).unwrap();
        std::fs::create_dir_all(dir.join("c.csv").join("inside")).unwrap();
        let (at, _) = write_all(&files("new")).unwrap_err();
        assert_eq!(at, dir.join("c.csv"));
        assert_eq!(std::fs::read_to_string(dir.join("a.md")).unwrap(), "old");
        assert_eq!(std::fs::read_to_string(dir.join("b.json")).unwrap(), "old");
        let mut left: Vec<String> =
            std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        left.sort();
        assert_eq!(left, ["a.md", "b.json", "c.csv"], "no temporary file is left");
        std::fs::remove_dir_all(dir.join("c.csv")).unwrap();
        write_all(&files("new")).unwrap();
        assert_eq!(std::fs::read_to_string(dir.join("c.csv")).unwrap(), "new");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_staged_file_goes_in_with_the_set_or_stays_staged() {
        let dir = std::env::temp_dir().join(format!("cadet-atomic-staged-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (streamed, staged) = (dir.join("log.jsonl"), dir.join(".log.jsonl.tmp"));
        std::fs::write(&streamed, "old log").unwrap();
        std::fs::write(&staged, "new log").unwrap();
        // A folder in the way of one file of the set: nothing is renamed,
        // and the staged temporary is left for its writer.
        std::fs::create_dir_all(dir.join("b.md").join("inside")).unwrap();
        let set = vec![(dir.join("a.json"), b"new".to_vec()), (dir.join("b.md"), b"new".to_vec())];
        let (at, _) = write_all_staged(&[(staged.clone(), streamed.clone())], &set).unwrap_err();
        assert_eq!(at, dir.join("b.md"));
        assert_eq!(std::fs::read_to_string(&streamed).unwrap(), "old log");
        assert!(staged.is_file() && !dir.join("a.json").exists() && !dir.join(".a.json.tmp").exists());
        std::fs::remove_dir_all(dir.join("b.md")).unwrap();
        write_all_staged(&[(staged.clone(), streamed.clone())], &set).unwrap();
        assert_eq!(std::fs::read_to_string(&streamed).unwrap(), "new log");
        assert!(!staged.exists());
        assert_eq!(std::fs::read_to_string(dir.join("b.md")).unwrap(), "new");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
