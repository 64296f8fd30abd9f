//! `GET /v1/sessions/{id}/export` and `POST /v1/sessions/import`: a session
//! as one JSON document, and a new session replayed from one (see
//! [`super::replay`] for what is replayed and compared).

use std::sync::Arc;

use axum::Json;
use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use tracing::Instrument as _;
use utoipa::IntoParams;

use super::AppState;
use super::dto::{EstimatorDto, SessionExport, SessionStatusDto, SessionView};
use super::extract::{ApiPath, ApiQuery, json_body_with_limit};
use super::legs::{fingerprint, solve_kind};
use super::problem::Problem;
use super::replay::{ExportDocument, Replay, export_session};
use super::sessions::{
    UAV_ID_RULE, load_session, location_headers, parse_session_id, session_view, store_problem,
    valid_uav_id,
};
use super::time::now_ms;
use crate::storage::{LegRecord, ListQuery, SessionId, SessionRecord, StoreError};
use rssi_core::geometry::Sample;
use rssi_core::session::SessionStatus;

/// Default largest body of `POST /v1/sessions/import`: 32 MiB, a
/// 10 000-leg session of 11-sample legs with its answers.
pub const DEFAULT_MAX_IMPORT_BYTES: usize = 32 * 1024 * 1024;

/// Export a session: its creation request, every leg as posted with the
/// answer it got, and its final status and estimate, as one JSON document
/// (`format` `rssi-locator.session-export/1`) that `POST /v1/sessions/import`
/// and `rssi-locator replay` read.
#[utoipa::path(
    get,
    path = "/v1/sessions/{id}/export",
    tag = "sessions",
    params(("id" = String, Path, description = "Session id (32 hex digits).")),
    responses(
        (status = 200, description = "The export.", body = SessionExport,
            headers(("Content-Disposition" = String, description = "`attachment; filename=\"session-<id>.json\"`"))),
        (status = 404, description = "No such session (`session_not_found`).", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn session_export(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> Result<(HeaderMap, Json<SessionExport>), Problem> {
    let sid = parse_session_id(&id)?;
    let record = load_session(&state, &sid, &id).await?;
    let export = export_session(&record, now_ms())?;
    let mut headers = HeaderMap::new();
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"session-{sid}.json\"")) {
        headers.insert(header::CONTENT_DISPOSITION, v);
    }
    Ok((headers, Json(export)))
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
/// would. The body may be up to `--max-import-bytes` (default 32 MiB).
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
        (status = 503, description = "A leg's solve outlasted the time limit (`solve_timeout`); nothing was stored.", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn session_import(
    State(state): State<AppState>,
    ApiQuery(pairs): ApiQuery,
    request: Request,
) -> Result<(StatusCode, HeaderMap, Json<SessionView>), Problem> {
    let params = parse_import_query(pairs)?;
    let verify = params.verify.unwrap_or(true);
    let bytes =
        json_body_with_limit(request, state.max_import_bytes(), "--max-import-bytes").await?;
    // Up to --max-import-bytes of JSON: parsed off the async threads.
    let doc = tokio::task::spawn_blocking(move || ExportDocument::parse(&bytes))
        .await
        .map_err(|e| Problem::internal(format!("export parse task failed: {e}")))??;
    let doc = Arc::new(doc);
    let id = SessionId::generate();
    let span = tracing::info_span!(
        "import",
        session.id = %id,
        source.session_id = %doc.export().source.session_id,
        import.verify = verify
    );
    import(&state, id, doc, verify, params.uav_id)
        .instrument(span)
        .await
}

/// An export of an active session cannot be imported under a UAV that has an
/// active session: say so before replaying its legs. (The store's create is
/// still the rule's authority, should a session start in between.)
async fn refuse_busy_uav(
    state: &AppState,
    doc: &ExportDocument,
    uav_id: &str,
) -> Result<(), Problem> {
    if doc.export().result.status != SessionStatusDto::Active {
        return Ok(());
    }
    let busy = state
        .store()
        .list(ListQuery {
            uav_id: Some(uav_id.to_owned()),
            status: Some(SessionStatus::Active),
            limit: 1,
            offset: 0,
        })
        .await
        .map_err(store_problem)?;
    match busy.items.into_iter().next() {
        Some(existing) => Err(store_problem(StoreError::ActiveSessionExists {
            uav_id: uav_id.to_owned(),
            existing: existing.id,
        })),
        None => Ok(()),
    }
}

async fn import(
    state: &AppState,
    id: SessionId,
    doc: Arc<ExportDocument>,
    verify: bool,
    uav_id: Option<String>,
) -> Result<(StatusCode, HeaderMap, Json<SessionView>), Problem> {
    let mut replay = Replay::start(&doc, verify, uav_id.as_deref())?;
    let uav_id = uav_id.unwrap_or_else(|| doc.export().request.uav_id.clone());
    refuse_busy_uav(state, &doc, &uav_id).await?;
    let estimator = EstimatorDto::from(replay.session().config().estimator);
    let kind = solve_kind(estimator);
    for index in 0..doc.leg_count() {
        let leg_doc = Arc::clone(&doc);
        let (back, result) = state
            .solver()
            .run(kind, move || {
                let result = replay.step(&leg_doc, index);
                (replay, result)
            })
            .await?;
        replay = back;
        if let Some(mismatch) = result?.mismatch {
            return Err(mismatch.problem());
        }
    }
    if let Some(mismatch) = replay.check_result(&doc)? {
        return Err(mismatch.problem());
    }

    let now = now_ms();
    let legs = doc
        .export()
        .legs
        .iter()
        .map(|leg| {
            let samples: Vec<Sample> = leg.samples.iter().copied().map(Into::into).collect();
            LegRecord {
                sequence: leg.sequence,
                fingerprint: fingerprint(&samples),
                received_at_ms: now,
            }
        })
        .collect::<Vec<_>>();
    let mut record = SessionRecord::new(id, uav_id, replay.into_session(), now);
    // One write per leg after the create, as if they had been posted.
    record.version += legs.len() as u64;
    record.legs = legs;
    let record = state.store().create(record).await.map_err(store_problem)?;
    let view = session_view(&record);
    state.metrics().session_created(estimator.as_str());
    tracing::info!(
        uav.id = %record.uav_id,
        session.legs = record.legs.len(),
        session.status = record.status().as_str(),
        "session imported"
    );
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
