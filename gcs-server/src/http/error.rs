//! The API's error: a status and the JSON body `{"error", "field"}`, and
//! the mapping of every lower layer's error to it. Internal details (the
//! database's or a parser's own words) stay in the server's log.

use axum::http::{HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde_json::json;

use crate::store::StoreError;
use crate::{interchange, planner, plants};

/// An error response: status and `{"error", "field"}`.
#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub error: String,
    pub field: Option<String>,
    /// Seconds for a `Retry-After` header (429, 503).
    pub retry_after_s: Option<u64>,
}

impl ApiError {
    pub fn new(status: StatusCode, error: impl Into<String>) -> Self {
        Self {
            status,
            error: error.into(),
            field: None,
            retry_after_s: None,
        }
    }

    /// A 500 whose detail stays in the server's log: clients learn that it
    /// failed, not the database's or the parser's inner words.
    pub fn internal(detail: impl std::fmt::Display) -> Self {
        tracing::error!("internal error: {detail}");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal error: the server could not complete the request (see its log)",
        )
    }

    pub fn retry_after(mut self, seconds: u64) -> Self {
        self.retry_after_s = Some(seconds.max(1));
        self
    }

    pub fn bad(error: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, error)
    }

    pub fn field(mut self, f: impl Into<String>) -> Self {
        self.field = Some(f.into());
        self
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut body = json!({"error": self.error});
        if let Some(f) = self.field {
            body["field"] = json!(f);
        }
        let mut resp = (self.status, Json(body)).into_response();
        if let Some(s) = self.retry_after_s {
            resp.headers_mut()
                .insert(axum::http::header::RETRY_AFTER, HeaderValue::from(s));
        }
        resp
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        match &e {
            StoreError::NotFound { .. } => ApiError::new(StatusCode::NOT_FOUND, e.to_string()),
            StoreError::Conflict(_) => ApiError::new(StatusCode::CONFLICT, e.to_string()),
            _ => ApiError::internal(e),
        }
    }
}

impl From<plants::ImportError> for ApiError {
    fn from(e: plants::ImportError) -> Self {
        // The first word before ':' of a parameter error is the field.
        let field = match &e {
            plants::ImportError::Format(s) => s.split(':').next().filter(|f| !f.contains(' ')),
            _ => None,
        }
        .map(str::to_string);
        let mut err = ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string());
        err.field = field;
        err
    }
}

impl From<planner::PlanError> for ApiError {
    fn from(e: planner::PlanError) -> Self {
        match &e {
            planner::PlanError::Param { field, .. } => {
                ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string()).field(field.clone())
            }
            planner::PlanError::Impossible(_) => {
                ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string())
            }
        }
    }
}

impl From<interchange::InterchangeError> for ApiError {
    fn from(e: interchange::InterchangeError) -> Self {
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.to_string())
    }
}

pub type ApiResult<T> = Result<T, ApiError>;
