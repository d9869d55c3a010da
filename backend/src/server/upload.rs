//! Reading an upload's multipart body: the `model`, `params` and `frames`
//! parts in the order they come, each bounded, handed to the intake
//! ([`super::intake`]) as they arrive.

use std::sync::Arc;

use axum::extract::Multipart;
use axum::extract::multipart::{Field, MultipartError};
use axum::http::StatusCode;

use super::blocking;
use super::error::{ApiError, clip};
use super::intake::Intake;
use super::state::ApiState;

/// Reads the body's parts and hands them to the intake in order. An error
/// here may stand for an earlier one the intake found ([`Intake::abandon`]).
pub(super) async fn receive(state: &ApiState, multipart: &mut Multipart, intake: &Intake) -> Result<(), ApiError> {
    let limits = state.limits;
    let stopped = |_| ApiError::internal("the upload intake stopped without saying why");
    let mut count = 0;
    let mut last_frame_bytes = 0;
    while let Some(mut field) = multipart.next_field().await.map_err(|e| multipart_error(&e))? {
        match field.name().unwrap_or_default() {
            "model" => {
                let name = text_field(&mut field, "model", 256).await?.trim().to_string();
                let catalog = Arc::clone(&state.catalog);
                let model = blocking(move || catalog.find(&name)).await??;
                intake.model(model).await.map_err(stopped)?;
            }
            "params" => intake.params(text_field(&mut field, "params", 4096).await?).await.map_err(stopped)?,
            "frames" => {
                let index = count;
                if index >= limits.max_frames {
                    return Err(ApiError::PayloadTooLarge(format!(
                        "more than {} frame files in one run (--max-frames)",
                        limits.max_frames
                    )));
                }
                count += 1;
                let name = display_name(&field, index);
                // The frames of a run are mostly one size: reserving the last
                // one's saves the copies of growing the buffer.
                let mut bytes = Vec::with_capacity(last_frame_bytes);
                while let Some(chunk) = field.chunk().await.map_err(|e| multipart_error(&e))? {
                    if (bytes.len() + chunk.len()) as u64 > limits.max_frame_bytes {
                        return Err(ApiError::PayloadTooLarge(format!(
                            "frame file `{name}` is over the {} byte frame limit (--max-frame-mb)",
                            limits.max_frame_bytes
                        )));
                    }
                    bytes.extend_from_slice(&chunk);
                }
                // A small frame after a large one gives the spare room back:
                // the read-ahead counts bytes received, not bytes reserved.
                if bytes.capacity() > 2 * bytes.len() {
                    bytes.shrink_to_fit();
                }
                last_frame_bytes = bytes.len();
                intake.frame(index, name, bytes).await.map_err(stopped)?;
            }
            other => {
                return Err(ApiError::UnknownField(format!(
                    "unknown field `{}`; the fields are `model`, `params` and `frames`",
                    clip(other, 40)
                )));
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
async fn text_field(field: &mut Field<'_>, what: &str, max: usize) -> Result<String, ApiError> {
    let mut bytes = Vec::new();
    while let Some(chunk) = field.chunk().await.map_err(|e| multipart_error(&e))? {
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
