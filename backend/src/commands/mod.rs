//! One module per subcommand that does more than hand over to another
//! module (`cadet serve` is [`crate::server::run`], `cadet frames synth`
//! [`crate::frames::synth::synth`]).

pub mod audit;
pub mod bench;
pub mod frames;

use std::io::Write;

/// Why a command's report did not reach stdout.
#[derive(Debug, thiserror::Error)]
pub enum StdoutError {
    /// Its reader went away (`cadet frames inspect DIR | head -1`): the rest
    /// is not wanted, and the command ends quietly, as a success.
    #[error("stdout was closed by its reader")]
    Closed,
    /// Anything else (`> /dev/full`) is the run's failure.
    #[error("writing the report to stdout: {0}")]
    Write(std::io::Error),
}

/// Writes `text` to stdout whole and flushes it; `print!` would panic where
/// stdout cannot take it.
pub fn write_stdout(text: &str) -> Result<(), StdoutError> {
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())
        .and_then(|()| out.flush())
        .map_err(|e| if e.kind() == std::io::ErrorKind::BrokenPipe { StdoutError::Closed } else { StdoutError::Write(e) })
}
