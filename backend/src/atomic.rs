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
}
