//! `GET /v1/sessions/{id}/export` and `POST /v1/sessions/import`: a session
//! as one JSON document (or as a map: GeoJSON, KML, a QGroundControl plan),
//! and a new session replayed from one.

use axum::Json;
use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde::de::IntoDeserializer as _;
use utoipa::{IntoParams, ToSchema};

use super::auth::Caller;
use super::extract::{ApiPath, ApiQuery, json_body_with_limit};
use super::{AppState, location_headers};
use crate::service::checks::{UAV_ID_RULE, valid_uav_id};
use crate::service::export::{self as use_case, MapFormat};
use crate::wire::problem::Problem;
use crate::wire::{ExportJson, SessionExport, SessionView};

/// What `GET /v1/sessions/{id}/export` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ExportFormat {
    /// The session export document (the default).
    Session,
    /// A map document.
    Map(MapFormat),
}

/// Query of `GET /v1/sessions/{id}/export`.
#[derive(Debug, Clone, Default, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ExportParams {
    /// `session` (the default): the session export document that
    /// `POST /v1/sessions/import` reads. `geojson`: RFC 7946 GeoJSON of the
    /// track, the samples with their RSSI, the estimate history, the current
    /// estimate, its 95 % ellipse and the next waypoint. `kml`: the same as
    /// KML for Google Earth. `plan`: the next leg as a QGroundControl `.plan`
    /// mission (`MAV_CMD_NAV_WAYPOINT` items). The map formats need a
    /// session with a geodetic origin (`frame`).
    #[param(value_type = Option<ExportFormatName>)]
    pub format: Option<String>,
}

/// The values of `format` of `GET /v1/sessions/{id}/export`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum ExportFormatName {
    Session,
    Geojson,
    Kml,
    Plan,
}

fn parse_export_query(pairs: Vec<(String, String)>) -> Result<ExportFormat, Problem> {
    let mut format = ExportFormat::Session;
    for (name, value) in pairs {
        match name.as_str() {
            "format" => {
                let name = ExportFormatName::deserialize(value.as_str().into_deserializer())
                    .map_err(|_: serde::de::value::Error| {
                        Problem::invalid_parameter(
                            "format",
                            "format must be one of session, geojson, kml, plan",
                        )
                    })?;
                format = match name {
                    ExportFormatName::Session => ExportFormat::Session,
                    ExportFormatName::Geojson => ExportFormat::Map(MapFormat::GeoJson),
                    ExportFormatName::Kml => ExportFormat::Map(MapFormat::Kml),
                    ExportFormatName::Plan => ExportFormat::Map(MapFormat::QgcPlan),
                };
            }
            other => {
                return Err(Problem::invalid_parameter(
                    other,
                    format!("unknown query parameter {other:?} (known: format)"),
                ));
            }
        }
    }
    Ok(format)
}

/// Export a session: by default its creation request, every leg as posted
/// with the answer it got, and its final status and estimate, as one JSON
/// document (`format` `rssi-locator.session-export/1`) that `POST
/// /v1/sessions/import` and `rssi-locator replay` read; with `format=geojson`,
/// `kml` or `plan` a map of it (sessions with a geodetic origin).
#[utoipa::path(
    get,
    path = "/v1/sessions/{id}/export",
    tag = "sessions",
    params(("id" = String, Path, description = "Session id (32 hex digits)."), ExportParams),
    responses(
        (status = 200, description = "The session export (`format=session`, JSON), the next leg as a QGroundControl plan (`format=plan`, JSON), GeoJSON (`format=geojson`) or KML (`format=kml`).",
            content(
                (ExportJson = "application/json"),
                (Object = "application/geo+json"),
                (String = "application/vnd.google-earth.kml+xml"),
            ),
            headers(("Content-Disposition" = String, description = "`attachment; filename=\"session-<id>.<json|geojson|kml|plan>\"`"))),
        (status = 400, description = "An unknown `format` or query parameter (`invalid_parameter`).", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such session (`session_not_found`).", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`format=plan` of a stopped session: no next leg (`session_closed`).", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "A map format of a session without a geodetic origin (`not_georeferenced`).", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn session_export(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
    ApiQuery(pairs): ApiQuery,
) -> Result<Response, Problem> {
    let format = parse_export_query(pairs)?;
    let (body, content_type, extension) = match format {
        ExportFormat::Session => {
            let export = use_case::export(state.service(), caller.tenant(), &id).await?;
            let mut response = Json(ExportJson::Session(Box::new(export))).into_response();
            attach(response.headers_mut(), &id, "json");
            return Ok(response);
        }
        ExportFormat::Map(map) => (
            use_case::map_export(state.service(), caller.tenant(), &id, map).await?,
            map.content_type(),
            map.extension(),
        ),
    };
    let mut response = body.into_response();
    response
        .headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    attach(response.headers_mut(), &id, extension);
    Ok(response)
}

/// `Content-Disposition: attachment` with the file name of session `id`'s export.
fn attach(headers: &mut HeaderMap, id: &str, extension: &str) {
    if let Ok(v) = HeaderValue::from_str(&format!(
        "attachment; filename=\"session-{id}.{extension}\""
    )) {
        headers.insert(header::CONTENT_DISPOSITION, v);
    }
}

/// Query of `POST /v1/sessions/import`.
#[derive(Debug, Clone, Default, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ImportParams {
    /// `true` (the default): every replayed leg's answer and the final result
    /// must equal the recorded ones, or the import fails with 422
    /// `replay_mismatch` and nothing is stored. `false`: replay the legs
    /// without comparing (the recorded answers, fingerprints and result
    /// must still be well-formed but are not read).
    pub verify: Option<bool>,
    /// The UAV of the new session [default: the export's `request.uav_id`]
    /// (a UAV flies one active session at a time, so importing an active
    /// session next to its original needs another UAV id).
    pub uav_id: Option<String>,
}

fn parse_import_query(pairs: Vec<(String, String)>) -> Result<ImportParams, Problem> {
    let mut params = ImportParams::default();
    for (name, value) in pairs {
        match name.as_str() {
            "verify" => {
                params.verify = Some(match value.as_str() {
                    "true" => true,
                    "false" => false,
                    _ => {
                        return Err(Problem::invalid_parameter(
                            "verify",
                            "verify must be true or false",
                        ));
                    }
                });
            }
            "uav_id" => {
                if !valid_uav_id(&value) {
                    return Err(Problem::invalid_parameter("uav_id", UAV_ID_RULE));
                }
                params.uav_id = Some(value);
            }
            other => {
                return Err(Problem::invalid_parameter(
                    other,
                    format!("unknown query parameter {other:?} (known: verify, uav_id)"),
                ));
            }
        }
    }
    Ok(params)
}

/// Import a session export as a new session.
///
/// Re-creates the session from the export's `request` and replays every leg
/// through the solver in order, each leg one solve within the solve time
/// limit. By default (`verify=true`) each replayed answer must equal the
/// recorded one, except `session_id` and `received_at`, number for number
/// (bit for bit), as must the fingerprint of each leg's samples and the final
/// `result`; the first difference is a 422 `replay_mismatch` whose `field`
/// points at it (e.g. `/legs/3/outcome/estimate/position/x_m`) with the
/// `recorded` and `replayed` values. Nothing is stored unless every leg
/// replays: the new session and all its legs are committed at once. The new
/// session (new id, times of the import) continues exactly as the original
/// would. The body may be up to `--max-import-bytes` (default 8 MiB).
#[utoipa::path(
    post,
    path = "/v1/sessions/import",
    tag = "sessions",
    params(ImportParams),
    request_body = SessionExport,
    responses(
        (status = 201, description = "Imported: the new session, with every leg.", body = SessionView,
            headers(("Location" = String, description = "Path of the new session"))),
        (status = 400, description = "Malformed JSON (`malformed_json`) or a bad query parameter (`invalid_parameter`).", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The UAV already has an active session (`uav_has_active_session`); import under another `uav_id`.", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body larger than `--max-import-bytes` (`payload_too_large`).", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not `application/json` (`unsupported_media_type`).", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Another format (`unsupported_export_format`), a document off the schema or an invalid request or leg (`invalid_body`, `invalid_config`, the leg codes of `POST /v1/sessions/{id}/legs`, with `field` under `/request` or `/legs/N`), or a replay that differs from the recording (`replay_mismatch`).", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "A leg's solve outlasted the time limit (`solve_timeout`) or the session store failed (`storage_unavailable`); nothing was stored; retry after `Retry-After` seconds.", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn session_import(
    State(state): State<AppState>,
    caller: Caller,
    ApiQuery(pairs): ApiQuery,
    request: Request,
) -> Result<(StatusCode, HeaderMap, Json<SessionView>), Problem> {
    let params = parse_import_query(pairs)?;
    let verify = params.verify.unwrap_or(true);
    let bytes = json_body_with_limit(
        request,
        state.service().max_import_bytes(),
        "--max-import-bytes",
    )
    .await?;
    let view = use_case::import(
        state.service(),
        caller.tenant(),
        bytes,
        verify,
        params.uav_id,
    )
    .await?;
    let headers = location_headers(&view.links.self_);
    Ok((StatusCode::CREATED, headers, Json(view)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn import_query_names_the_bad_parameter() {
        let q = |pairs: &[(&str, &str)]| {
            parse_import_query(
                pairs
                    .iter()
                    .map(|(a, b)| ((*a).to_owned(), (*b).to_owned()))
                    .collect(),
            )
        };
        assert_eq!(q(&[]).ok().map(|p| p.verify), Some(None));
        assert_eq!(
            q(&[("verify", "false")]).ok().map(|p| p.verify),
            Some(Some(false))
        );
        assert_eq!(
            q(&[("verify", "no")]).err().and_then(|p| p.field),
            Some("verify".to_owned())
        );
        assert_eq!(
            q(&[("uav_id", "a b")]).err().and_then(|p| p.field),
            Some("uav_id".to_owned())
        );
        assert_eq!(
            q(&[("dry_run", "1")]).err().and_then(|p| p.field),
            Some("dry_run".to_owned())
        );
    }
}
