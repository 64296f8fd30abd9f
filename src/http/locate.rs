//! `POST /v1/locate`: one estimate from one set of samples, no session.

use axum::Json;
use axum::extract::State;

use super::AppState;
use super::extract::ApiJson;
use crate::service::locate as use_case;
use crate::wire::problem::Problem;
use crate::wire::{LocateRequest, LocateResponse};

/// Estimate the source from one set of samples with the chosen method.
///
/// `pso_lm` is the paper's per-leg estimator (with the leg confidence and a
/// geometry covariance), `batch_ml` the maximum-likelihood estimate over all
/// samples (with covariance), `trilateration` and `weighted_centroid` the
/// paper's baselines (no covariance).
#[utoipa::path(
    post,
    path = "/v1/locate",
    tag = "locate",
    request_body = LocateRequest,
    responses(
        (status = 200, description = "The estimate.", body = LocateResponse),
        (status = 400, description = "Malformed JSON (`malformed_json`).", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body too large (`payload_too_large`).", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not `application/json` (`unsupported_media_type`).", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Samples or settings rejected, or no estimate found (`no_estimate`); `field` names the input.", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "The solve outlasted the time limit (`solve_timeout`).", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn locate(
    State(state): State<AppState>,
    caller: super::auth::Caller,
    ApiJson(body): ApiJson<LocateRequest>,
) -> Result<Json<LocateResponse>, Problem> {
    Ok(Json(
        use_case::locate(state.service(), caller.tenant(), body).await?,
    ))
}
