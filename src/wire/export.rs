//! Session exports: the document `GET /v1/sessions/{id}/export` writes and `POST /v1/sessions/import` reads.

use super::*;

/// The `format` of the session exports this server writes and reads.
pub const SESSION_EXPORT_FORMAT: &str = "rssi-locator.session-export/1";

/// Batch settings added after exports of this format were first written,
/// each with the value that reproduces what a server did before it existed.
/// An export's `request` has every default filled in, so a field missing
/// from its `solver.batch` predates that field: [`fill_legacy_batch_settings`]
/// puts the old behaviour there, and the import replays as recorded.
pub fn legacy_batch_settings() -> [(&'static str, serde_json::Value); 4] {
    use serde_json::Value;
    [
        ("grid_search", Value::String("exhaustive".into())),
        ("structured_covariance", Value::Bool(false)),
        ("exponent_uncertainty", Value::Null),
        ("likelihood_region_points_per_axis", Value::Null),
    ]
}

/// Fill the settings of [`legacy_batch_settings`] missing from an export's
/// `request` (a JSON object; anything else is left for the parser to refuse).
pub fn fill_legacy_batch_settings(request: &mut serde_json::Value) {
    use serde_json::{Map, Value};
    let batch = request
        .as_object_mut()
        .map(|r| {
            r.entry("solver")
                .or_insert_with(|| Value::Object(Map::new()))
        })
        .and_then(Value::as_object_mut)
        .map(|solver| {
            solver
                .entry("batch")
                .or_insert_with(|| Value::Object(Map::new()))
        })
        .and_then(Value::as_object_mut);
    if let Some(batch) = batch {
        for (name, value) in legacy_batch_settings() {
            batch.entry(name).or_insert(value);
        }
    }
}

/// A session as one self-describing JSON document: how it was created, every
/// leg as posted with the answer it got, and where it ended.
/// `GET /v1/sessions/{id}/export` writes it; `POST /v1/sessions/import` and
/// `rssi-locator replay` re-create the session from `request` and replay
/// `legs` through the solver, checking every answer against the recorded one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SessionExport {
    /// Format and version of this document: `rssi-locator.session-export/1`.
    pub format: String,
    /// The exported session (informational: an import does not read it).
    pub source: ExportSource,
    /// The create request that re-creates the session: what it was created
    /// with, every default filled in and the seed explicit (`seed` is required
    /// on import).
    pub request: SessionCreate,
    /// Every leg in order, leg 1 first.
    pub legs: Vec<ExportedLeg>,
    /// The session after its last leg.
    pub result: ExportResult,
}

/// Where an export comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExportSource {
    /// Id of the exported session.
    pub session_id: String,
    /// Its UAV.
    pub uav_id: String,
    /// When it was created, RFC 3339 UTC.
    pub created_at: String,
    /// When it was last written, RFC 3339 UTC.
    pub updated_at: String,
    /// Its store version when exported.
    pub version: u64,
    /// When the export was made, RFC 3339 UTC.
    pub exported_at: String,
    /// The program that wrote the export (`rssi-locator <version>`).
    pub generator: String,
}

/// One leg as posted and the answer it got.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExportedLeg {
    /// The leg's sequence number (leg k of the array has sequence k + 1).
    pub sequence: u64,
    /// When the leg was committed, RFC 3339 UTC.
    pub received_at: String,
    /// The idempotency fingerprint of the samples (`fnv1a64:…`, over the
    /// exact bits of every number); checked on a verifying import.
    pub fingerprint: String,
    /// The samples as posted.
    pub samples: Vec<SampleDto>,
    /// The answer the leg got (as `POST /v1/sessions/{id}/legs` returned it).
    pub outcome: LegOutcomeView,
}

/// Where a session stands after its last leg.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExportResult {
    /// Status after the last leg.
    pub status: SessionStatusDto,
    /// Why the session stopped (absent while active).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop_reason: Option<StopReasonDto>,
    /// Legs ingested.
    pub legs_ingested: u64,
    /// The final estimate (absent without legs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimate: Option<EstimateView>,
    /// Where the next leg would go (absent once stopped), m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next_waypoint: Option<Position>,
}

impl From<&rssi_core::session::Session> for ExportResult {
    fn from(s: &rssi_core::session::Session) -> Self {
        let last = s.last_outcome();
        Self {
            status: s.status().into(),
            stop_reason: last.and_then(|o| o.stop_reason.as_ref()).map(Into::into),
            legs_ingested: s.legs().len() as u64,
            estimate: last.map(Into::into),
            next_waypoint: s.next_waypoint().map(Into::into),
        }
    }
}

impl SessionCreate {
    /// The request that re-creates `session` for `uav_id`: its configuration
    /// with every default filled in, its start, seed and no-fly zones.
    /// `None` when the session holds a setting the API cannot express.
    pub fn recreating(uav_id: &str, session: &rssi_core::session::Session) -> Option<Self> {
        let view = SessionConfigView::from(session.config());
        let request = Self {
            uav_id: uav_id.to_owned(),
            start: StartPosition::enu(session.start().x_m, session.start().y_m),
            roi: view.roi,
            channel: view.channel,
            flight: view.flight,
            estimator: view.estimator,
            confidence: view.confidence,
            solver: view.solver,
            termination: view.termination,
            seed: Some(session.seed()),
            no_fly_zones: session
                .no_fly_zones()
                .iter()
                .map(|z| NoFlyZone {
                    vertices_m: z.vertices_m.clone(),
                })
                .collect(),
            frame: None,
        };
        (request.to_config() == *session.config()).then_some(request)
    }
}
