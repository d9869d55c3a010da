//! One error type for every failure a handler can meet, each variant
//! answering with one code of the API (`cadet_api::ErrorCode`) or, for a
//! refused upload, the code its reason names; answered as
//! `{"error": {"code", "message"}}` with its status. Internal details are
//! logged on the server and never sent: a 500 says only that something
//! failed and where to look.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Json, Response};
use cadet_api::{ErrorBody, ErrorCode, ErrorDetail};

#[derive(Debug)]
pub enum ApiError {
    NotFound(String),
    PayloadTooLarge(String),
    /// The queue is full or the server is stopping: retry after a while.
    Busy {
        message: String,
        retry_after_s: u32,
    },
    /// Logged where it happened ([`ApiError::internal`]); the client hears no detail.
    Internal,
    InvalidParams(String),
    InvalidModelName(String),
    UnknownModel(String),
    InvalidField(String),
    /// The body is not the multipart form it should be (its status is the
    /// rejection's: 400, 413 or 415).
    InvalidMultipart {
        status: StatusCode,
        message: String,
    },
    UnknownField(String),
    MissingModel,
    NoFrames,
    InvalidFrame(String),
    FrameDoesNotFitModel(String),
    InvalidLastEventId(String),
    Timeout(String),
    Unauthorized,
    MethodNotAllowed,
    NotInterrupted(String),
    /// A resume whose head file is no longer the one the run began with.
    ModelChanged(String),
    /// A request the framework refused before a handler ran (a path or query
    /// that does not parse), with the status it chose.
    Rejected {
        status: StatusCode,
        message: String,
    },
}

impl ApiError {
    /// Logs `detail` and answers a 500 that does not repeat it.
    pub fn internal(detail: impl std::fmt::Display) -> Self {
        eprintln!("cadet serve: internal error: {detail}");
        Self::Internal
    }

    pub fn status(&self) -> StatusCode {
        match self {
            Self::NotFound(_) => StatusCode::NOT_FOUND,
            Self::PayloadTooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            Self::Busy { .. } => StatusCode::SERVICE_UNAVAILABLE,
            Self::Internal => StatusCode::INTERNAL_SERVER_ERROR,
            Self::InvalidMultipart { status, .. } | Self::Rejected { status, .. } => *status,
            Self::FrameDoesNotFitModel(_) => StatusCode::UNPROCESSABLE_ENTITY,
            Self::Timeout(_) => StatusCode::REQUEST_TIMEOUT,
            Self::Unauthorized => StatusCode::UNAUTHORIZED,
            Self::MethodNotAllowed => StatusCode::METHOD_NOT_ALLOWED,
            Self::NotInterrupted(_) | Self::ModelChanged(_) => StatusCode::CONFLICT,
            Self::InvalidParams(_)
            | Self::InvalidModelName(_)
            | Self::UnknownModel(_)
            | Self::InvalidField(_)
            | Self::UnknownField(_)
            | Self::MissingModel
            | Self::NoFrames
            | Self::InvalidFrame(_)
            | Self::InvalidLastEventId(_) => StatusCode::BAD_REQUEST,
        }
    }

    pub fn code(&self) -> ErrorCode {
        match self {
            Self::NotFound(_) => ErrorCode::NotFound,
            Self::PayloadTooLarge(_) => ErrorCode::PayloadTooLarge,
            Self::Busy { .. } => ErrorCode::Busy,
            Self::Internal => ErrorCode::Internal,
            Self::InvalidParams(_) => ErrorCode::InvalidParams,
            Self::InvalidModelName(_) => ErrorCode::InvalidModelName,
            Self::UnknownModel(_) => ErrorCode::UnknownModel,
            Self::InvalidField(_) => ErrorCode::InvalidField,
            Self::InvalidMultipart { .. } => ErrorCode::InvalidMultipart,
            Self::UnknownField(_) => ErrorCode::UnknownField,
            Self::MissingModel => ErrorCode::MissingModel,
            Self::NoFrames => ErrorCode::NoFrames,
            Self::InvalidFrame(_) => ErrorCode::InvalidFrame,
            Self::FrameDoesNotFitModel(_) => ErrorCode::FrameDoesNotFitModel,
            Self::InvalidLastEventId(_) => ErrorCode::InvalidLastEventId,
            Self::Timeout(_) => ErrorCode::Timeout,
            Self::Unauthorized => ErrorCode::Unauthorized,
            Self::MethodNotAllowed => ErrorCode::MethodNotAllowed,
            Self::NotInterrupted(_) => ErrorCode::NotInterrupted,
            Self::ModelChanged(_) => ErrorCode::ModelChanged,
            Self::Rejected { status, .. } => match *status {
                StatusCode::NOT_FOUND => ErrorCode::NotFound,
                StatusCode::METHOD_NOT_ALLOWED => ErrorCode::MethodNotAllowed,
                StatusCode::REQUEST_TIMEOUT => ErrorCode::Timeout,
                StatusCode::PAYLOAD_TOO_LARGE => ErrorCode::PayloadTooLarge,
                StatusCode::URI_TOO_LONG => ErrorCode::UriTooLong,
                StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE => ErrorCode::HeadersTooLarge,
                s if s.is_server_error() => ErrorCode::Internal,
                _ => ErrorCode::BadRequest,
            },
        }
    }

    /// What the client reads.
    pub fn message(&self) -> &str {
        match self {
            Self::NotFound(m)
            | Self::PayloadTooLarge(m)
            | Self::Busy { message: m, .. }
            | Self::InvalidParams(m)
            | Self::InvalidModelName(m)
            | Self::UnknownModel(m)
            | Self::InvalidField(m)
            | Self::InvalidMultipart { message: m, .. }
            | Self::Rejected { message: m, .. }
            | Self::UnknownField(m)
            | Self::InvalidFrame(m)
            | Self::FrameDoesNotFitModel(m)
            | Self::InvalidLastEventId(m)
            | Self::Timeout(m)
            | Self::NotInterrupted(m)
            | Self::ModelChanged(m) => m,
            Self::Internal => "internal server error; the server log has the details",
            Self::MissingModel => "the `model` field is missing (a name from GET /api/models)",
            Self::NoFrames => "no `frames` file parts: attach one or more .safetensors frame files",
            Self::Unauthorized => "send `Authorization: Bearer <token>` (the server's --token)",
            Self::MethodNotAllowed => "this route does not take that method",
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = ErrorBody { error: ErrorDetail { code: self.code(), message: self.message().to_string() } };
        let mut response = (self.status(), Json(body)).into_response();
        if let Self::Busy { retry_after_s, .. } = self {
            response.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(retry_after_s));
        }
        if let Self::Unauthorized = self {
            response.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        response
    }
}

/// At most `n` characters of client input, for a message that echoes it.
pub(super) fn clip(s: &str, n: usize) -> String {
    s.chars().take(n).collect()
}

impl From<super::store::StoreError> for ApiError {
    fn from(e: super::store::StoreError) -> Self {
        Self::internal(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::to_bytes;

    #[test]
    fn every_error_is_the_json_shape_with_its_status() {
        let busy = ApiError::Busy { message: String::from("queue full"), retry_after_s: 10 }.into_response();
        assert_eq!(busy.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(busy.headers()[header::RETRY_AFTER], "10");
        let body = tokio::runtime::Builder::new_current_thread().build().unwrap().block_on(to_bytes(busy.into_body(), 1 << 10)).unwrap();
        assert_eq!(&body[..], br#"{"error":{"code":"busy","message":"queue full"}}"#);
        let denied = ApiError::Unauthorized.into_response();
        assert_eq!(
            (denied.status(), &denied.headers()[header::WWW_AUTHENTICATE]),
            (StatusCode::UNAUTHORIZED, &HeaderValue::from_static("Bearer"))
        );
        assert_eq!(ApiError::FrameDoesNotFitModel(String::new()).status(), StatusCode::UNPROCESSABLE_ENTITY);
        assert_eq!(ApiError::internal("disk on fire").message(), "internal server error; the server log has the details");
    }
}
