//! Requests in a session's declared frame translated into ENU metres before
//! the core sees them, and the core's ENU answers translated back: the one
//! place the contract's geodetic members meet [`LocalFrame`].
#![allow(
    clippy::result_large_err,
    reason = "a Problem is the cold path: one ~180-byte move per rejected request, next to the JSON it becomes"
)]

use rssi_core::geometry::{Point3, Sample};
use serde::{Deserialize, Serialize};

use super::{GeoError, Geodetic, LocalFrame, check_lat_lon};
use crate::wire::problem::{Problem, ProblemCode};
use crate::wire::{
    AltReference, EstimateView, FrameKind, FrameSettings, FrameView, GeoEllipse, GeoPosition,
    GeoRegion, GeodeticView, HeightReference, LatLon, OriginSettings, OriginSource, Position,
    RegionSettings, SampleDto, SessionCreate, StartPosition,
};

/// Points per edge where a latitude/longitude region is sampled to find the
/// ENU box that holds it (a parallel bulges by ~1 mm per km of edge at 45°:
/// the samples bound it to far below that).
const REGION_EDGE_POINTS: usize = 64;
/// Vertex bounds of a polygon region (as for no-fly zones).
const MIN_POLYGON_VERTICES: usize = 3;
const MAX_POLYGON_VERTICES: usize = 256;

/// The caution of an estimate outside a polygon ROI (the solvers search the
/// polygon's bounding box, so an estimate may lie in a corner it leaves out).
pub const OUTSIDE_ROI_POLYGON_WARNING: &str = "the estimate lies outside the polygon of the region of interest (the search covers the polygon's bounding box): the source may be outside the area declared";

/// A session's resolved frame: its kind, the origin in use and its ENU
/// frame, and the polygon of a polygon ROI (empty for none or a box).
#[derive(Debug, Clone, PartialEq)]
pub struct SessionFrame {
    pub kind: FrameKind,
    pub origin: OriginSettings,
    pub origin_from: OriginSource,
    pub local: LocalFrame,
    pub roi_polygon: Vec<LatLon>,
}

/// What the store keeps of a frame (as opaque JSON beside the core session).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StoredFrame {
    kind: FrameKind,
    origin: OriginSettings,
    origin_from: OriginSource,
    /// Absent (and not written) unless the ROI was given as a polygon.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    roi_polygon: Vec<LatLon>,
}

fn coordinate(pointer: impl Into<String>, message: impl Into<String>) -> Problem {
    Problem::new(ProblemCode::InvalidCoordinate, message).with_field(pointer)
}

fn geo_problem(parent: &str, e: GeoError) -> Problem {
    coordinate(
        format!("{parent}/{}", e.field),
        format!("{}: {}", parent.trim_start_matches('/'), e.message),
    )
}

/// The ellipsoidal height of `origin`, or why it has none.
fn ellipsoid_height_m(origin: &OriginSettings, at: &str) -> Result<f64, Problem> {
    match (origin.height_reference, origin.geoid_undulation_m) {
        (HeightReference::Ellipsoid, None) => Ok(origin.height_m),
        (HeightReference::Ellipsoid, Some(_)) => Err(coordinate(
            format!("{at}/geoid_undulation_m"),
            "geoid_undulation_m is only for height_reference amsl",
        )),
        (HeightReference::Amsl, Some(n)) if n.is_finite() => Ok(origin.height_m + n),
        (HeightReference::Amsl, _) => Err(coordinate(
            format!("{at}/geoid_undulation_m"),
            "height_reference amsl needs geoid_undulation_m (the geoid height above the ellipsoid at the origin, m)",
        )),
    }
}

impl SessionFrame {
    fn new(
        kind: FrameKind,
        origin: OriginSettings,
        origin_from: OriginSource,
        at: &str,
    ) -> Result<Self, Problem> {
        let height_m = ellipsoid_height_m(&origin, at)?;
        let local = LocalFrame::new(Geodetic {
            lat_deg: origin.lat_deg,
            lon_deg: origin.lon_deg,
            height_m,
        })
        .map_err(|e| geo_problem(at, e))?;
        Ok(Self {
            kind,
            origin,
            origin_from,
            local,
            roi_polygon: Vec::new(),
        })
    }

    /// The frame as the store keeps it (JSON).
    pub fn to_stored(&self) -> String {
        let stored = StoredFrame {
            kind: self.kind,
            origin: self.origin,
            origin_from: self.origin_from,
            roi_polygon: self.roi_polygon.clone(),
        };
        // A struct of numbers and unit enums always serialises.
        serde_json::to_string(&stored).unwrap_or_default()
    }

    /// The frame of a stored record (`None`: an ENU session without origin).
    pub fn from_stored(json: Option<&str>) -> Result<Option<Self>, Problem> {
        let Some(json) = json else { return Ok(None) };
        let stored: StoredFrame = serde_json::from_str(json)
            .map_err(|e| Problem::internal(format!("stored frame unreadable: {e}")))?;
        let mut frame = Self::new(stored.kind, stored.origin, stored.origin_from, "/frame")
            .map_err(|p| Problem::internal(format!("stored frame invalid: {}", p.detail)))?;
        frame.roi_polygon = stored.roi_polygon;
        Ok(Some(frame))
    }

    /// The declaration that re-creates this frame (the origin explicit, a
    /// polygon ROI again as the polygon).
    pub fn settings(&self) -> FrameSettings {
        FrameSettings {
            kind: self.kind,
            origin: Some(self.origin),
            roi: (!self.roi_polygon.is_empty()).then(|| GeoRegion {
                lat_min_deg: None,
                lat_max_deg: None,
                lon_min_deg: None,
                lon_max_deg: None,
                polygon: self.roi_polygon.clone(),
            }),
        }
    }

    /// `request` (the ENU creation request of a session in this frame, as
    /// exported) re-declaring the frame: a polygon ROI as the polygon, the
    /// ENU box it gave left to be derived again (the same box, bit for bit:
    /// the origin is explicit), as a create request gives it once.
    pub fn redeclare(&self, request: &mut SessionCreate) {
        request.frame = Some(self.settings());
        if !self.roi_polygon.is_empty() {
            let default = RegionSettings::default();
            request.roi = RegionSettings {
                x_min_m: default.x_min_m,
                x_max_m: default.x_max_m,
                y_min_m: default.y_min_m,
                y_max_m: default.y_max_m,
                ..request.roi
            };
        }
    }

    /// Add the cautions this frame knows of to an answer's `estimate`: an
    /// estimate outside the polygon ROI (horizontally, by the even-odd rule).
    pub fn annotate(&self, estimate: &mut EstimateView) {
        if self.roi_polygon.is_empty() {
            return;
        }
        let vertices_m: Option<Vec<[f64; 2]>> = self
            .roi_polygon
            .iter()
            .map(|&p| self.horizontal(p, "/frame/roi/polygon").ok())
            .collect();
        let Some(vertices_m) = vertices_m else { return };
        let polygon = rssi_core::planner::Polygon { vertices_m };
        let p = estimate.position;
        if !polygon.contains(p.x_m, p.y_m)
            && !estimate
                .warnings
                .iter()
                .any(|w| w == OUTSIDE_ROI_POLYGON_WARNING)
        {
            estimate
                .warnings
                .push(OUTSIDE_ROI_POLYGON_WARNING.to_owned());
        }
    }

    pub fn view(&self) -> FrameView {
        FrameView {
            kind: self.kind,
            origin: self.origin,
            origin_from: self.origin_from,
            origin_ellipsoid_height_m: self.local.origin().height_m,
        }
    }

    /// The WGS84 position of the ENU point `p`.
    pub fn geo_position(&self, p: Point3) -> GeoPosition {
        let g = self.local.to_geodetic([p.x_m, p.y_m, p.z_m]);
        GeoPosition {
            lat_deg: g.lat_deg,
            lon_deg: g.lon_deg,
            height_m: g.height_m,
            alt_above_origin_m: g.height_m - self.local.origin().height_m,
        }
    }

    /// The WGS84 copy of an answer's estimate, ellipse and next waypoint.
    pub fn geodetic_view(
        &self,
        estimate: Option<&EstimateView>,
        next_waypoint: Option<Position>,
    ) -> GeodeticView {
        let centre = estimate.map(|e| Point3::from(e.position));
        GeodeticView {
            estimate: centre.map(|c| self.geo_position(c)),
            error_ellipse: estimate.zip(centre).and_then(|(e, c)| {
                let ellipse = e.error_ellipse?;
                Some(GeoEllipse {
                    centre: self.geo_position(c),
                    probability: ellipse.probability,
                    semi_major_m: ellipse.semi_major_m,
                    semi_minor_m: ellipse.semi_minor_m,
                    azimuth_deg: self
                        .local
                        .axis_azimuth_deg([c.x_m, c.y_m, c.z_m], ellipse.orientation_deg),
                })
            }),
            next_waypoint: next_waypoint.map(|w| self.geo_position(w.into())),
        }
    }

    /// East and north of a latitude/longitude at the origin's height, m.
    fn horizontal(&self, p: LatLon, at: &str) -> Result<[f64; 2], Problem> {
        check_lat_lon(p.lat_deg, p.lon_deg).map_err(|e| geo_problem(at, e))?;
        let enu = self.local.to_enu(Geodetic {
            lat_deg: p.lat_deg,
            lon_deg: p.lon_deg,
            height_m: self.local.origin().height_m,
        });
        Ok([enu[0], enu[1]])
    }

    /// The core sample of sample `index` posted to a `wgs84` session.
    fn sample(&self, s: &SampleDto, index: usize) -> Result<Sample, Problem> {
        let at = format!("/samples/{index}");
        if s.position.is_some() {
            return Err(coordinate(
                format!("{at}/position"),
                format!(
                    "samples[{index}].position: this session is in the wgs84 frame; give lat_deg, lon_deg, alt_m and alt_reference, not ENU positions"
                ),
            ));
        }
        let need = |value: Option<f64>, name: &str| {
            value.ok_or_else(|| {
                coordinate(
                    format!("{at}/{name}"),
                    format!("samples[{index}].{name}: missing (a wgs84 sample needs lat_deg, lon_deg, alt_m and alt_reference)"),
                )
            })
        };
        let lat_deg = need(s.lat_deg, "lat_deg")?;
        let lon_deg = need(s.lon_deg, "lon_deg")?;
        let alt_m = need(s.alt_m, "alt_m")?;
        let reference = s.alt_reference.ok_or_else(|| {
            coordinate(
                format!("{at}/alt_reference"),
                format!("samples[{index}].alt_reference: missing (above_origin or above_ground)"),
            )
        })?;
        check_lat_lon(lat_deg, lon_deg).map_err(|e| geo_problem(&at, e))?;
        let enu = self.local.to_enu(Geodetic {
            lat_deg,
            lon_deg,
            height_m: self.local.origin().height_m + alt_m,
        });
        let z_m = match reference {
            AltReference::AboveOrigin => enu[2],
            AltReference::AboveGround => alt_m,
        };
        Ok(Sample {
            position: Point3::new(enu[0], enu[1], z_m),
            rssi_dbm: s.rssi_dbm,
            timestamp_s: s.timestamp_s,
        })
    }

    /// The ENU box holding a latitude/longitude region.
    fn region(&self, r: &GeoRegion, heights: &RegionSettings) -> Result<RegionSettings, Problem> {
        let at = "/frame/roi";
        let bounds = [r.lat_min_deg, r.lat_max_deg, r.lon_min_deg, r.lon_max_deg];
        let ring: Vec<LatLon> = match (bounds, r.polygon.is_empty()) {
            ([None, None, None, None], false) => {
                let n = r.polygon.len();
                if !(MIN_POLYGON_VERTICES..=MAX_POLYGON_VERTICES).contains(&n) {
                    return Err(coordinate(
                        format!("{at}/polygon"),
                        format!(
                            "a polygon region has {MIN_POLYGON_VERTICES} to {MAX_POLYGON_VERTICES} vertices, not {n}"
                        ),
                    ));
                }
                r.polygon.clone()
            }
            ([Some(s), Some(n), Some(w), Some(e)], true) => {
                for (name, v, lat) in [
                    ("lat_min_deg", s, true),
                    ("lat_max_deg", n, true),
                    ("lon_min_deg", w, false),
                    ("lon_max_deg", e, false),
                ] {
                    let (la, lo) = if lat { (v, 0.0) } else { (0.0, v) };
                    check_lat_lon(la, lo).map_err(|e| {
                        coordinate(format!("{at}/{name}"), format!("{name}: {}", e.message))
                    })?;
                }
                if s >= n {
                    return Err(coordinate(
                        format!("{at}/lat_max_deg"),
                        "lat_max_deg must be north of lat_min_deg",
                    ));
                }
                if w >= e {
                    return Err(coordinate(
                        format!("{at}/lon_max_deg"),
                        "lon_max_deg must be east of lon_min_deg (a region across the antimeridian is not supported)",
                    ));
                }
                [(s, w), (s, e), (n, e), (n, w)]
                    .into_iter()
                    .map(|(lat_deg, lon_deg)| LatLon { lat_deg, lon_deg })
                    .collect()
            }
            _ => {
                return Err(coordinate(
                    at,
                    "a region is either the four bounds lat_min_deg, lat_max_deg, lon_min_deg, lon_max_deg or a polygon, not both and not part of one",
                ));
            }
        };
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for (k, a) in ring.iter().enumerate() {
            let b = ring[(k + 1) % ring.len()];
            for step in 0..REGION_EDGE_POINTS {
                let t = step as f64 / REGION_EDGE_POINTS as f64;
                let p = LatLon {
                    lat_deg: a.lat_deg + t * (b.lat_deg - a.lat_deg),
                    lon_deg: a.lon_deg + t * (b.lon_deg - a.lon_deg),
                };
                let xy = self.horizontal(p, &format!("{at}/polygon/{k}"))?;
                for d in 0..2 {
                    lo[d] = lo[d].min(xy[d]);
                    hi[d] = hi[d].max(xy[d]);
                }
            }
        }
        Ok(RegionSettings {
            x_min_m: lo[0],
            x_max_m: hi[0],
            y_min_m: lo[1],
            y_max_m: hi[1],
            ..*heights
        })
    }
}

/// The frame a create request declares (`None`: ENU without origin), with
/// the origin taken from the start when a `wgs84` frame gives none, and the
/// polygon of a polygon ROI (checked by [`enu_request`]).
pub fn request_frame(body: &SessionCreate) -> Result<Option<SessionFrame>, Problem> {
    let Some(frame) = &body.frame else {
        return Ok(None);
    };
    let mut resolved = resolve_origin(body, frame)?;
    if let (Some(f), Some(region)) = (resolved.as_mut(), frame.roi.as_ref()) {
        f.roi_polygon.clone_from(&region.polygon);
    }
    Ok(resolved)
}

fn resolve_origin(
    body: &SessionCreate,
    frame: &FrameSettings,
) -> Result<Option<SessionFrame>, Problem> {
    match (frame.kind, frame.origin) {
        (kind, Some(origin)) => {
            SessionFrame::new(kind, origin, OriginSource::Request, "/frame/origin").map(Some)
        }
        (FrameKind::Enu, None) => {
            if frame.roi.is_some() {
                return Err(coordinate(
                    "/frame/origin",
                    "a latitude/longitude roi needs an origin: declare frame.origin",
                ));
            }
            Ok(None)
        }
        (FrameKind::Wgs84, None) => {
            let (Some(lat_deg), Some(lon_deg)) = (body.start.lat_deg, body.start.lon_deg) else {
                return Err(coordinate(
                    "/frame/origin",
                    "a wgs84 session needs an origin: give frame.origin, or start.lat_deg and start.lon_deg to put it at the start",
                ));
            };
            let origin = OriginSettings {
                lat_deg,
                lon_deg,
                height_m: 0.0,
                height_reference: HeightReference::Ellipsoid,
                geoid_undulation_m: None,
            };
            SessionFrame::new(FrameKind::Wgs84, origin, OriginSource::Start, "/start").map(Some)
        }
    }
}

/// `body` with every position in ENU metres (start `x_m`/`y_m`, `roi` box,
/// no `frame`), ready for the core, and the frame it declared.
pub fn enu_request(body: &SessionCreate) -> Result<(SessionCreate, Option<SessionFrame>), Problem> {
    let frame = request_frame(body)?;
    let mut enu = body.clone();
    enu.frame = None;
    let start = &body.start;
    let geodetic_start = match (start.lat_deg, start.lon_deg) {
        (None, None) => None,
        (Some(lat_deg), Some(lon_deg)) => Some(LatLon { lat_deg, lon_deg }),
        (Some(_), None) => {
            return Err(coordinate(
                "/start/lon_deg",
                "start.lon_deg is missing (lat_deg is given)",
            ));
        }
        (None, Some(_)) => {
            return Err(coordinate(
                "/start/lat_deg",
                "start.lat_deg is missing (lon_deg is given)",
            ));
        }
    };
    let (x_m, y_m) = match (geodetic_start, &frame) {
        (Some(_), Some(f)) if f.kind == FrameKind::Enu => {
            return Err(coordinate(
                "/start/lat_deg",
                "this session is in the ENU frame: give start.x_m and start.y_m",
            ));
        }
        (Some(_), None) => {
            return Err(coordinate(
                "/start/lat_deg",
                "start.lat_deg needs a wgs84 frame: declare frame.kind wgs84",
            ));
        }
        (Some(p), Some(f)) => {
            if start.x_m.is_some() || start.y_m.is_some() {
                let name = if start.x_m.is_some() { "x_m" } else { "y_m" };
                return Err(coordinate(
                    format!("/start/{name}"),
                    "give the start once: lat_deg/lon_deg or x_m/y_m, not both",
                ));
            }
            let [x, y] = f.horizontal(p, "/start")?;
            (x, y)
        }
        (None, _) => {
            let missing = |name: &str| {
                Problem::new(
                    ProblemCode::InvalidBody,
                    format!("start: missing field `{name}`"),
                )
                .with_field(format!("/start/{name}"))
            };
            (
                start.x_m.ok_or_else(|| missing("x_m"))?,
                start.y_m.ok_or_else(|| missing("y_m"))?,
            )
        }
    };
    enu.start = StartPosition {
        z_m: start.z_m,
        ..StartPosition::enu(x_m, y_m)
    };
    if let (Some(region), Some(f)) = (body.frame.as_ref().and_then(|d| d.roi.as_ref()), &frame) {
        let default = RegionSettings::default();
        let box_given = [
            body.roi.x_min_m != default.x_min_m,
            body.roi.x_max_m != default.x_max_m,
            body.roi.y_min_m != default.y_min_m,
            body.roi.y_max_m != default.y_max_m,
        ];
        if box_given.into_iter().any(|g| g) {
            return Err(coordinate(
                "/roi",
                "give the search region once: frame.roi (latitude/longitude) or the roi box (x/y), not both; roi may still set z_min_m and z_max_m",
            ));
        }
        enu.roi = f.region(region, &body.roi)?;
    }
    Ok((enu, frame))
}

/// The core samples of a leg posted to a session with `frame` (ENU samples
/// when it has none or an ENU one; geodetic ones in a `wgs84` session), or
/// the problem of the first sample in the wrong form.
pub fn leg_samples(
    frame: Option<&SessionFrame>,
    samples: &[SampleDto],
) -> Result<Vec<Sample>, Problem> {
    match frame {
        Some(f) if f.kind == FrameKind::Wgs84 => samples
            .iter()
            .enumerate()
            .map(|(k, s)| f.sample(s, k))
            .collect(),
        _ => crate::wire::enu_samples(samples),
    }
}
