//! Map exports of a georeferenced session: GeoJSON (RFC 7946), KML for
//! Google Earth and the next leg as a QGroundControl `.plan` mission. Each
//! is built from the session's ENU numbers and its frame, so the map shows
//! exactly what the API answers.

use std::fmt::Write as _;

use rssi_core::geometry::{ErrorEllipse, Point3, Sample};
use rssi_core::session::Session;
use serde_json::{Value, json};

use super::translate::SessionFrame;
use crate::wire::{
    EstimateView, GeoPosition, QgcGeoFence, QgcMission, QgcMissionItem, QgcPlan, QgcRallyPoints,
};

/// Vertices of the 95 % ellipse's ring (the first repeated at the end).
const ELLIPSE_VERTICES: usize = 72;
/// MAVLink `MAV_CMD_NAV_WAYPOINT`.
pub const MAV_CMD_NAV_WAYPOINT: u32 = 16;
/// MAVLink `MAV_FRAME_GLOBAL_RELATIVE_ALT`: altitude relative to home (the origin).
pub const MAV_FRAME_GLOBAL_RELATIVE_ALT: u32 = 3;
/// MAVLink `MAV_AUTOPILOT_GENERIC`: the plan suits any autopilot.
const MAV_AUTOPILOT_GENERIC: u32 = 0;
/// MAVLink `MAV_TYPE_QUADROTOR`.
const MAV_TYPE_QUADROTOR: u32 = 2;
/// QGroundControl's `.plan` file and mission object versions.
const PLAN_FILE_VERSION: u32 = 1;
const PLAN_MISSION_VERSION: u32 = 2;
const PLAN_GEOFENCE_VERSION: u32 = 2;
const PLAN_RALLY_VERSION: u32 = 2;
/// QGroundControl's "altitude relative to launch" plan altitude mode.
const QGC_ALTITUDE_MODE_RELATIVE: u32 = 1;
/// Speeds written into the mission for QGroundControl's time estimates, m/s.
const PLAN_CRUISE_SPEED_M_S: f64 = 15.0;
const PLAN_HOVER_SPEED_M_S: f64 = 5.0;
/// RSSI span of the KML sample colours, dBm (weakest blue, strongest red).
const KML_RSSI_COLOUR_SPAN_DBM: (f64, f64) = (-100.0, -40.0);

/// What a map export shows of one session.
pub struct MapSession<'a> {
    pub session_id: &'a str,
    pub uav_id: &'a str,
    pub session: &'a Session,
    pub frame: &'a SessionFrame,
}

impl MapSession<'_> {
    fn geo(&self, p: Point3) -> GeoPosition {
        self.frame.geo_position(p)
    }

    fn samples(&self) -> impl Iterator<Item = (usize, usize, &Sample)> {
        self.session
            .legs()
            .iter()
            .enumerate()
            .flat_map(|(leg, samples)| {
                samples
                    .iter()
                    .enumerate()
                    .map(move |(k, s)| (leg + 1, k, s))
            })
    }

    fn current(&self) -> Option<EstimateView> {
        self.session.last_outcome().map(Into::into)
    }

    /// The 95 % ellipse as a closed ring of ground points, counter-clockwise
    /// seen from above (the right-hand rule of RFC 7946 for an exterior ring).
    fn ellipse_ring(&self) -> Option<Vec<GeoPosition>> {
        let estimate = self.current()?;
        let e = estimate.error_ellipse?;
        let centre = Point3::from(estimate.position);
        Some(
            ErrorEllipse::from(e)
                .ring(&centre, ELLIPSE_VERTICES)
                .into_iter()
                .map(|p| self.geo(p))
                .collect(),
        )
    }

    /// Where the next leg starts: the end of the last flown leg (its last
    /// sample, at the flight altitude), or the start before any leg.
    fn next_leg_start(&self) -> Point3 {
        let altitude_m = self.session.config().planner.altitude_m;
        match self.session.legs().last().and_then(|l| l.last()) {
            Some(s) => Point3::new(s.position.x_m, s.position.y_m, altitude_m),
            None => self.session.start(),
        }
    }
}

fn lon_lat_h(p: &GeoPosition) -> Value {
    json!([p.lon_deg, p.lat_deg, p.height_m])
}

fn feature(geometry: Value, properties: Value) -> Value {
    json!({"type": "Feature", "geometry": geometry, "properties": properties})
}

/// The session as a GeoJSON FeatureCollection (RFC 7946: positions
/// `[longitude, latitude, ellipsoidal height]`, exterior rings
/// counter-clockwise): the flown track, every sample with its RSSI, the
/// estimate after each leg, the current estimate, its 95 % ellipse and the
/// next waypoint. Each feature's `kind` property says which it is.
pub fn geojson(m: &MapSession<'_>) -> Value {
    let mut features = Vec::new();
    let track: Vec<Value> = m
        .samples()
        .map(|(_, _, s)| lon_lat_h(&m.geo(s.position)))
        .collect();
    if track.len() >= 2 {
        features.push(feature(
            json!({"type": "LineString", "coordinates": track}),
            json!({"kind": "track", "uav_id": m.uav_id}),
        ));
    }
    for (leg, index, s) in m.samples() {
        features.push(feature(
            json!({"type": "Point", "coordinates": lon_lat_h(&m.geo(s.position))}),
            json!({"kind": "sample", "leg": leg, "index": index, "rssi_dbm": s.rssi_dbm}),
        ));
    }
    for (k, o) in m.session.outcomes().iter().enumerate() {
        features.push(feature(
            json!({"type": "Point", "coordinates": lon_lat_h(&m.geo(o.estimate))}),
            json!({"kind": "estimate_history", "leg": k + 1}),
        ));
    }
    if let Some(e) = m.current() {
        let g = m.geo(e.position.into());
        let mut props = json!({"kind": "estimate", "legs": m.session.outcomes().len(), "confidence": e.confidence});
        if let Some(ellipse) = m.frame.geodetic_view(Some(&e), None).error_ellipse {
            props["semi_major_m"] = json!(ellipse.semi_major_m);
            props["semi_minor_m"] = json!(ellipse.semi_minor_m);
            props["azimuth_deg"] = json!(ellipse.azimuth_deg);
        }
        features.push(feature(
            json!({"type": "Point", "coordinates": lon_lat_h(&g)}),
            props,
        ));
    }
    if let (Some(ring), Some(e)) = (m.ellipse_ring(), m.current().and_then(|e| e.error_ellipse)) {
        let ring: Vec<Value> = ring.iter().map(lon_lat_h).collect();
        features.push(feature(
            json!({"type": "Polygon", "coordinates": [ring]}),
            json!({"kind": "error_ellipse", "probability": e.probability}),
        ));
    }
    if let Some(w) = m.session.next_waypoint() {
        features.push(feature(
            json!({"type": "Point", "coordinates": lon_lat_h(&m.geo(w))}),
            json!({"kind": "next_waypoint", "leg": m.session.outcomes().len() + 1}),
        ));
    }
    json!({
        "type": "FeatureCollection",
        "features": features,
        "properties": {"session_id": m.session_id, "uav_id": m.uav_id},
    })
}

/// `text` with XML's five special characters escaped.
fn xml_escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c => out.push(c),
        }
    }
    out
}

/// KML `lon,lat,alt` of an ENU point, the altitude above the ground under
/// it (`relativeToGround`: the frame's up coordinate, as the solvers see it).
fn kml_coord(m: &MapSession<'_>, p: Point3) -> String {
    let g = m.geo(p);
    format!("{},{},{}", g.lon_deg, g.lat_deg, p.z_m)
}

/// KML colour `aabbggrr` of an RSSI: blue (weak) to red (strong).
fn rssi_colour(rssi_dbm: f64) -> String {
    let (lo, hi) = KML_RSSI_COLOUR_SPAN_DBM;
    let t = ((rssi_dbm - lo) / (hi - lo)).clamp(0.0, 1.0);
    let red = (255.0 * t).round() as u8;
    let blue = 255 - red;
    format!("ff{blue:02x}00{red:02x}")
}

fn placemark(out: &mut String, name: &str, style: &str, extra: &str, geometry: &str) {
    let _ = writeln!(
        out,
        "<Placemark><name>{}</name><styleUrl>#{style}</styleUrl>{extra}{geometry}</Placemark>",
        xml_escape(name)
    );
}

/// The session as a KML 2.2 document with the content of [`geojson`],
/// styled: the track as a line, samples coloured by RSSI (with it in
/// `ExtendedData`), the estimate history, the current estimate, its 95 %
/// ellipse as a polygon and the next waypoint.
pub fn kml(m: &MapSession<'_>) -> String {
    let mut out = String::new();
    out.push_str("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    out.push_str("<kml xmlns=\"http://www.opengis.net/kml/2.2\">\n<Document>\n");
    let _ = writeln!(
        out,
        "<name>{}</name>",
        xml_escape(&format!(
            "rssi-locator session {} ({})",
            m.session_id, m.uav_id
        ))
    );
    out.push_str(concat!(
        "<Style id=\"track\"><LineStyle><color>ffffffff</color><width>2</width></LineStyle></Style>\n",
        "<Style id=\"sample\"><IconStyle><scale>0.5</scale></IconStyle><LabelStyle><scale>0</scale></LabelStyle></Style>\n",
        "<Style id=\"history\"><IconStyle><color>ff00ffff</color><scale>0.6</scale></IconStyle><LabelStyle><scale>0</scale></LabelStyle></Style>\n",
        "<Style id=\"estimate\"><IconStyle><color>ff0000ff</color><scale>1.2</scale></IconStyle></Style>\n",
        "<Style id=\"ellipse\"><LineStyle><color>ff0000ff</color><width>2</width></LineStyle><PolyStyle><color>400000ff</color></PolyStyle></Style>\n",
        "<Style id=\"waypoint\"><IconStyle><color>ff00ff00</color><scale>1.0</scale></IconStyle></Style>\n",
    ));
    let track: Vec<String> = m
        .samples()
        .map(|(_, _, s)| kml_coord(m, s.position))
        .collect();
    if track.len() >= 2 {
        placemark(
            &mut out,
            "track",
            "track",
            "",
            &format!(
                "<LineString><altitudeMode>relativeToGround</altitudeMode><coordinates>{}</coordinates></LineString>",
                track.join(" ")
            ),
        );
    }
    out.push_str("<Folder><name>samples</name>\n");
    for (leg, index, s) in m.samples() {
        let extra = format!(
            "<Style><IconStyle><color>{}</color></IconStyle></Style><ExtendedData><Data name=\"leg\"><value>{leg}</value></Data><Data name=\"rssi_dbm\"><value>{}</value></Data></ExtendedData>",
            rssi_colour(s.rssi_dbm),
            s.rssi_dbm
        );
        placemark(
            &mut out,
            &format!("leg {leg} sample {index}: {} dBm", s.rssi_dbm),
            "sample",
            &extra,
            &format!(
                "<Point><altitudeMode>relativeToGround</altitudeMode><coordinates>{}</coordinates></Point>",
                kml_coord(m, s.position)
            ),
        );
    }
    out.push_str("</Folder>\n<Folder><name>estimate history</name>\n");
    for (k, o) in m.session.outcomes().iter().enumerate() {
        placemark(
            &mut out,
            &format!("estimate after leg {}", k + 1),
            "history",
            "",
            &format!(
                "<Point><coordinates>{}</coordinates></Point>",
                kml_coord(m, o.estimate)
            ),
        );
    }
    out.push_str("</Folder>\n");
    if let Some(e) = m.current() {
        placemark(
            &mut out,
            "estimate",
            "estimate",
            "",
            &format!(
                "<Point><coordinates>{}</coordinates></Point>",
                kml_coord(m, e.position.into())
            ),
        );
    }
    if let Some(ring) = m.ellipse_ring() {
        let coords: Vec<String> = ring
            .iter()
            .map(|g| format!("{},{},0", g.lon_deg, g.lat_deg))
            .collect();
        placemark(
            &mut out,
            "95 % error ellipse",
            "ellipse",
            "",
            &format!(
                "<Polygon><tessellate>1</tessellate><outerBoundaryIs><LinearRing><coordinates>{}</coordinates></LinearRing></outerBoundaryIs></Polygon>",
                coords.join(" ")
            ),
        );
    }
    if let Some(w) = m.session.next_waypoint() {
        placemark(
            &mut out,
            "next waypoint",
            "waypoint",
            "",
            &format!(
                "<Point><altitudeMode>relativeToGround</altitudeMode><coordinates>{}</coordinates></Point>",
                kml_coord(m, w)
            ),
        );
    }
    out.push_str("</Document>\n</kml>\n");
    out
}

fn plan_waypoint(jump_id: u32, g: &GeoPosition, altitude_m: f64) -> QgcMissionItem {
    QgcMissionItem {
        item_type: "SimpleItem".to_owned(),
        auto_continue: true,
        command: MAV_CMD_NAV_WAYPOINT,
        do_jump_id: jump_id,
        frame: MAV_FRAME_GLOBAL_RELATIVE_ALT,
        // hold 0 s, acceptance radius and pass radius to the autopilot, yaw unchanged.
        params: [
            Some(0.0),
            Some(0.0),
            Some(0.0),
            None,
            Some(g.lat_deg),
            Some(g.lon_deg),
            Some(altitude_m),
        ],
        altitude_m,
        altitude_mode: QGC_ALTITUDE_MODE_RELATIVE,
        amsl_alt_above_terrain_m: None,
    }
}

/// The next leg as a QGroundControl `.plan`: two `MAV_CMD_NAV_WAYPOINT`
/// items, the leg's start and its end, at the flight altitude relative to
/// home (`MAV_FRAME_GLOBAL_RELATIVE_ALT`), home planned at the origin.
/// `None` once the session has stopped (there is no next leg).
pub fn plan(m: &MapSession<'_>) -> Option<QgcPlan> {
    let end = m.session.next_waypoint()?;
    let altitude_m = m.session.config().planner.altitude_m;
    let start = m.geo(m.next_leg_start());
    let end = m.geo(end);
    let origin = m.frame.local.origin();
    Some(QgcPlan {
        file_type: "Plan".to_owned(),
        version: PLAN_FILE_VERSION,
        ground_station: concat!("rssi-locator ", env!("CARGO_PKG_VERSION")).to_owned(),
        mission: QgcMission {
            version: PLAN_MISSION_VERSION,
            firmware_type: MAV_AUTOPILOT_GENERIC,
            vehicle_type: MAV_TYPE_QUADROTOR,
            cruise_speed: PLAN_CRUISE_SPEED_M_S,
            hover_speed: PLAN_HOVER_SPEED_M_S,
            global_plan_altitude_mode: QGC_ALTITUDE_MODE_RELATIVE,
            planned_home_position: [origin.lat_deg, origin.lon_deg, m.frame.origin.height_m],
            items: vec![
                plan_waypoint(1, &start, altitude_m),
                plan_waypoint(2, &end, altitude_m),
            ],
        },
        geo_fence: QgcGeoFence {
            circles: Vec::new(),
            polygons: Vec::new(),
            version: PLAN_GEOFENCE_VERSION,
        },
        rally_points: QgcRallyPoints {
            points: Vec::new(),
            version: PLAN_RALLY_VERSION,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rssi_colours_run_from_blue_to_red() {
        assert_eq!(rssi_colour(-120.0), "ffff0000");
        assert_eq!(rssi_colour(-30.0), "ff0000ff");
        assert_eq!(xml_escape("a<b&'\""), "a&lt;b&amp;&apos;&quot;");
    }
}
