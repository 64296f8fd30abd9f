//! Session exports: the document `GET /v1/sessions/{id}/export` writes and `POST /v1/sessions/import` reads.

use super::*;

/// The `format` of the session exports this server writes and reads.
pub const SESSION_EXPORT_FORMAT: &str = "rssi-locator.session-export/1";

/// Batch settings added after exports of this format were first written,
/// each with the value that reproduces what a server did before it existed.
/// An export's `request` has every default filled in, so a field missing
/// from its `solver.batch` predates that field: [`fill_legacy_solver_settings`]
/// puts the old behaviour there, and the import replays as recorded.
pub fn legacy_batch_settings() -> [(&'static str, serde_json::Value); 12] {
    use serde_json::Value;
    [
        ("grid_search", Value::String("exhaustive".into())),
        ("estimate_nugget", Value::Bool(false)),
        ("structured_covariance", Value::Bool(false)),
        ("exponent_uncertainty", Value::Null),
        ("likelihood_region_points_per_axis", Value::Null),
        ("structured_information", Value::Bool(false)),
        ("correlation_pairs", Value::String("flight_order".into())),
        ("structure_estimate", Value::String("correlogram".into())),
        ("information_nugget", Value::Bool(false)),
        ("plain_fit_information", Value::Bool(false)),
        ("structure_allowance", Value::Bool(false)),
        ("likelihood_mass_points_per_axis", Value::Null),
    ]
}

/// Fusion settings added after exports of this format were first written,
/// as [`legacy_batch_settings`] are for `solver.batch`.
pub fn legacy_fusion_settings() -> [(&'static str, serde_json::Value); 1] {
    [("covariance", serde_json::Value::String("legs".into()))]
}

/// Fill the settings of [`legacy_batch_settings`] and
/// [`legacy_fusion_settings`] missing from an export's `request` (a JSON
/// object; anything else is left for the parser to refuse).
pub fn fill_legacy_solver_settings(request: &mut serde_json::Value) {
    use serde_json::{Map, Value};
    let Some(solver) = request.as_object_mut().map(|r| {
        r.entry("solver")
            .or_insert_with(|| Value::Object(Map::new()))
    }) else {
        return;
    };
    let mut fill = |section: &str, legacy: &[(&'static str, Value)]| {
        let members = solver
            .as_object_mut()
            .map(|solver| {
                solver
                    .entry(section)
                    .or_insert_with(|| Value::Object(Map::new()))
            })
            .and_then(Value::as_object_mut);
        if let Some(members) = members {
            for (name, value) in legacy {
                members.entry(*name).or_insert_with(|| value.clone());
            }
        }
    };
    fill("batch", &legacy_batch_settings());
    fill("fusion", &legacy_fusion_settings());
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

/// The JSON answers of `GET /v1/sessions/{id}/export`: the session export
/// (`format=session`, the default) or the next leg as a QGroundControl plan
/// (`format=plan`). Told apart by their required fields (`format` and
/// `fileType`).
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
#[serde(untagged)]
pub enum ExportJson {
    Session(Box<SessionExport>),
    Plan(Box<QgcPlan>),
}

/// The next leg as a QGroundControl `.plan` file (`format=plan`): the fields
/// QGroundControl's Plan file format requires, with the leg's start and end
/// as the mission's two waypoints.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
#[serde(rename_all = "camelCase")]
pub struct QgcPlan {
    /// Always `Plan`.
    pub file_type: String,
    /// Plan file format version (1).
    pub version: u32,
    /// The writer: `rssi-locator <version>`.
    pub ground_station: String,
    pub mission: QgcMission,
    /// Empty: the service plans no geofence.
    pub geo_fence: QgcGeoFence,
    /// Empty: the service plans no rally points.
    pub rally_points: QgcRallyPoints,
}

/// The mission of a QGroundControl plan.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
#[serde(rename_all = "camelCase")]
pub struct QgcMission {
    /// Mission object version (2).
    pub version: u32,
    /// MAVLink `MAV_AUTOPILOT` (0, generic: any autopilot).
    pub firmware_type: u32,
    /// MAVLink `MAV_TYPE` (2, quadrotor).
    pub vehicle_type: u32,
    /// Cruise speed for QGroundControl's time estimates, m/s.
    pub cruise_speed: f64,
    /// Hover speed for QGroundControl's time estimates, m/s.
    pub hover_speed: f64,
    /// QGroundControl's altitude mode (1: relative to launch).
    pub global_plan_altitude_mode: u32,
    /// Home: latitude and longitude in degrees, height in metres (the
    /// session's geodetic origin).
    pub planned_home_position: [f64; 3],
    /// The leg's start, then its end.
    pub items: Vec<QgcMissionItem>,
}

/// One `MAV_CMD_NAV_WAYPOINT` item of a QGroundControl mission.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct QgcMissionItem {
    /// Always `SimpleItem`.
    #[serde(rename = "type")]
    pub item_type: String,
    #[serde(rename = "autoContinue")]
    pub auto_continue: bool,
    /// MAVLink command (16, `MAV_CMD_NAV_WAYPOINT`).
    pub command: u32,
    /// 1-based item number.
    #[serde(rename = "doJumpId")]
    pub do_jump_id: u32,
    /// MAVLink frame (3, `MAV_FRAME_GLOBAL_RELATIVE_ALT`).
    pub frame: u32,
    /// The command's seven parameters: hold time (s), acceptance radius and
    /// pass radius (0: the autopilot's own), yaw (null: unchanged),
    /// latitude and longitude in degrees, altitude in metres above home.
    pub params: [Option<f64>; 7],
    /// Altitude above home, m.
    #[serde(rename = "Altitude")]
    pub altitude_m: f64,
    /// QGroundControl's altitude mode (1: relative to launch).
    #[serde(rename = "AltitudeMode")]
    pub altitude_mode: u32,
    /// Always null (no terrain following).
    #[serde(rename = "AMSLAltAboveTerrain")]
    pub amsl_alt_above_terrain_m: Option<f64>,
}

/// The geofence of a QGroundControl plan: always empty.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct QgcGeoFence {
    #[schema(value_type = Vec<Object>)]
    pub circles: Vec<serde_json::Value>,
    #[schema(value_type = Vec<Object>)]
    pub polygons: Vec<serde_json::Value>,
    /// Geofence object version (2).
    pub version: u32,
}

/// The rally points of a QGroundControl plan: always empty.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct QgcRallyPoints {
    #[schema(value_type = Vec<Object>)]
    pub points: Vec<serde_json::Value>,
    /// Rally point object version (2).
    pub version: u32,
}
