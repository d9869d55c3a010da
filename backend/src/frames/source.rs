//! Where a frame file's bytes are, and reading them: a file, or a range of
//! a file (the server keeps a run's uploads in one pack file).

use std::path::PathBuf;

use super::{Frame, FrameLimits, Problem, parse_frame};

/// A frame file to audit: read from `path` (or the byte `range` of it),
/// named `name` (its stem is the frame id when the file's metadata has
/// none). The CLI passes the same path twice; the server keeps a run's
/// uploads in one file under a generated name and the client's file name
/// here, so both give the same records.
#[derive(Debug, Clone)]
pub struct FrameSource {
    pub path: PathBuf,
    pub name: PathBuf,
    /// `(offset, length)` in bytes, when `path` holds more than this frame.
    pub range: Option<(u64, u64)>,
}

impl FrameSource {
    pub fn at(path: PathBuf) -> Self {
        Self { name: path.clone(), path, range: None }
    }
}

/// Reads and validates the frame `source` points to.
pub(crate) fn read_frame_source(source: &FrameSource, limits: &FrameLimits) -> Result<Frame, Vec<Problem>> {
    parse_frame(&read_bytes(source, limits)?, &source.name, limits)
}

/// The bytes of a frame file (or of its range), at most the limits' file size.
pub(crate) fn read_bytes(source: &FrameSource, limits: &FrameLimits) -> Result<Vec<u8>, Vec<Problem>> {
    let unreadable = |e: std::io::Error| vec![Problem::Unreadable(e.to_string())];
    let too_large = |bytes| vec![Problem::TooLarge { bytes, limit: limits.max_file_bytes }];
    let bytes = match source.range {
        None => {
            use std::io::Read;
            // Asked before opening: a device or a pipe has no size to check
            // and may never end, and opening a pipe waits for its writer.
            let meta = std::fs::metadata(&source.path).map_err(unreadable)?;
            if !meta.is_file() {
                return Err(vec![Problem::Unreadable(String::from("not a regular file (a frame is one .safetensors file)"))]);
            }
            if meta.len() > limits.max_file_bytes {
                return Err(too_large(meta.len()));
            }
            // Kernel files (/proc, /sys) say 0 bytes whatever they hold, and
            // some block when read (/proc/kmsg); a frame is never empty.
            if meta.len() == 0 {
                return Err(vec![Problem::Unreadable(String::from(
                    "empty (0 bytes); a frame is a .safetensors file, at least its 8-byte header length",
                ))]);
            }
            let file = std::fs::File::open(&source.path).map_err(unreadable)?;
            // Bounded however the file grows while it is read.
            let mut bytes = Vec::with_capacity(usize::try_from(meta.len()).unwrap_or(0));
            file.take(limits.max_file_bytes + 1).read_to_end(&mut bytes).map_err(unreadable)?;
            if bytes.len() as u64 > limits.max_file_bytes {
                return Err(too_large(bytes.len() as u64));
            }
            bytes
        }
        Some((offset, length)) => {
            use std::io::{Read, Seek, SeekFrom};
            if length > limits.max_file_bytes {
                return Err(too_large(length));
            }
            let mut file = std::fs::File::open(&source.path).map_err(unreadable)?;
            file.seek(SeekFrom::Start(offset)).map_err(unreadable)?;
            let mut bytes = vec![0; usize::try_from(length).map_err(|_| too_large(length))?];
            file.read_exact(&mut bytes).map_err(unreadable)?;
            bytes
        }
    };
    Ok(bytes)
}
