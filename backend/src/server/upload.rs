//! Reading an upload's multipart body: the `model`, `params` and `frames`
//! parts in the order they come, each bounded, handed to the intake
//! ([`super::intake`]) as they arrive. `model` and `params` come at most
//! once: a second one would change what the frames were checked against.

use std::future::Future;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::extract::Multipart;
use axum::extract::multipart::{Field, MultipartError};
use axum::http::StatusCode;

use super::blocking;
use super::error::{ApiError, clip};
use super::intake::{Intake, UploadError};
use super::runs::Runner;
use super::state::ApiState;
use crate::settings::UPLOAD_GRACE;

/// Holds an upload to the slowest rate the server accepts: after
/// [`UPLOAD_GRACE`], the body's average rate must stay at or above
/// `min_bytes_per_s`, or the upload is refused and its queue place freed.
/// An upload still arriving when the server begins to stop is refused too:
/// it would hold the shutdown for as long as it takes, then be a run that
/// never starts.
#[derive(Debug)]
struct Pace<'a> {
    started: Instant,
    bytes: u64,
    min_bytes_per_s: u64,
    runner: &'a Runner,
}

/// How often a waiting upload looks whether the server is stopping.
const STOP_POLL: Duration = Duration::from_millis(200);

impl<'a> Pace<'a> {
    fn new(min_bytes_per_s: u64, runner: &'a Runner) -> Self {
        Self { started: Instant::now(), bytes: 0, min_bytes_per_s, runner }
    }

    /// When the next bytes must have arrived for the average to hold.
    fn deadline(&self) -> Option<Instant> {
        (self.min_bytes_per_s > 0).then(|| {
            // Byte counts far below 2^52: the cast is exact (cast_precision_loss is allowed workspace-wide).
            let earned = Duration::from_secs_f64(self.bytes as f64 / self.min_bytes_per_s as f64);
            self.started + earned.max(UPLOAD_GRACE)
        })
    }

    /// Awaits the next piece of the body within the deadline, while the
    /// server is not stopping.
    async fn within<T>(&self, next: impl Future<Output = T>) -> Result<T, ApiError> {
        let deadline = self.deadline();
        let mut next = std::pin::pin!(next);
        loop {
            if self.runner.stopping() {
                return Err(ApiError::Busy {
                    message: "the server is shutting down: nothing of this upload was stored; send it again when the server is back".into(),
                    retry_after_s: 30,
                });
            }
            let too_slow = async {
                match deadline {
                    Some(d) => tokio::time::sleep_until(d.into()).await,
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                out = &mut next => return Ok(out),
                () = too_slow => return Err(ApiError::Timeout(format!(
                    "the upload arrived slower than the server's minimum of {} KiB/s (--min-upload-kib-per-s); nothing was stored and its queue place was given back",
                    self.min_bytes_per_s / 1024
                ))),
                () = tokio::time::sleep(STOP_POLL) => {}
            }
        }
    }
}

/// Reads the body's parts and hands them to the intake in order.
pub(super) async fn receive(state: &ApiState, multipart: &mut Multipart, intake: &Intake) -> Result<(), UploadError> {
    let limits = state.limits;
    let mut pace = Pace::new(limits.min_upload_bytes_per_s, &state.runner);
    let mut count = 0;
    let mut last_frame_bytes = 0;
    let (mut seen_model, mut seen_params) = (false, false);
    while let Some(mut field) = pace.within(multipart.next_field()).await?.map_err(|e| multipart_error(&e))? {
        let name = field.name().unwrap_or_default().to_string();
        for (singleton, seen) in [("model", &mut seen_model), ("params", &mut seen_params)] {
            if name == singleton {
                if *seen {
                    return Err(ApiError::InvalidField(format!(
                        "field `{singleton}` appears more than once; send it once (only `frames` repeats)"
                    ))
                    .into());
                }
                *seen = true;
            }
        }
        match name.as_str() {
            "model" => {
                let name = text_field(&mut field, "model", 256, &mut pace).await?.trim().to_string();
                let catalog = Arc::clone(&state.catalog);
                // As the directory is now: a head replaced or deleted since
                // it was last seen is not the one this run would record.
                let model = blocking(move || catalog.find_current(&name)).await??;
                intake.model(model).await?;
            }
            "params" => intake.params(text_field(&mut field, "params", 4096, &mut pace).await?).await?,
            "frames" => {
                let index = count;
                if index >= limits.max_frames {
                    return Err(ApiError::PayloadTooLarge(format!(
                        "more than {} frame files in one run (--max-frames)",
                        limits.max_frames
                    ))
                    .into());
                }
                count += 1;
                let name = display_name(&field, index);
                // The frames of a run are mostly one size: reserving the last
                // one's saves the copies of growing the buffer.
                let mut bytes = Vec::with_capacity(last_frame_bytes);
                while let Some(chunk) = pace.within(field.chunk()).await?.map_err(|e| multipart_error(&e))? {
                    pace.bytes += chunk.len() as u64;
                    if (bytes.len() + chunk.len()) as u64 > limits.max_frame_bytes {
                        return Err(ApiError::PayloadTooLarge(format!(
                            "frame file `{name}` is over the {} byte frame limit (--max-frame-mb)",
                            limits.max_frame_bytes
                        ))
                        .into());
                    }
                    bytes.extend_from_slice(&chunk);
                }
                // A small frame after a large one gives the spare room back:
                // the read-ahead counts bytes received, not bytes reserved.
                if bytes.capacity() > 2 * bytes.len() {
                    bytes.shrink_to_fit();
                }
                last_frame_bytes = bytes.len();
                intake.frame(index, name, bytes).await?;
            }
            other => {
                return Err(ApiError::UnknownField(format!(
                    "unknown field `{}`; the fields are `model`, `params` and `frames`",
                    clip(other, 40)
                ))
                .into());
            }
        }
    }
    Ok(())
}

/// The client's file name without any directory part, printable, bounded.
fn display_name(field: &Field<'_>, index: usize) -> String {
    let raw = field.file_name().unwrap_or_default();
    let base = raw.rsplit(['/', '\\']).next().unwrap_or_default();
    let clean: String = base.chars().filter(|c| !c.is_control()).take(200).collect();
    if clean.is_empty() || clean == "." || clean == ".." { format!("frame_{index:04}.safetensors") } else { clean }
}

/// Reads a text field of at most `max` bytes.
async fn text_field(field: &mut Field<'_>, what: &str, max: usize, pace: &mut Pace<'_>) -> Result<String, ApiError> {
    let mut bytes = Vec::new();
    while let Some(chunk) = pace.within(field.chunk()).await?.map_err(|e| multipart_error(&e))? {
        pace.bytes += chunk.len() as u64;
        bytes.extend_from_slice(&chunk);
        if bytes.len() > max {
            return Err(ApiError::InvalidField(format!("field `{what}` is over {max} bytes")));
        }
    }
    String::from_utf8(bytes).map_err(|_| ApiError::InvalidField(format!("field `{what}` is not UTF-8 text")))
}

fn multipart_error(e: &MultipartError) -> ApiError {
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::PayloadTooLarge("the upload is over the server's body limit (--max-upload-mb); send fewer frames per run".into())
    } else {
        ApiError::InvalidMultipart {
            status: StatusCode::BAD_REQUEST,
            message: format!("the multipart body is malformed: {}", e.body_text()),
        }
    }
}
