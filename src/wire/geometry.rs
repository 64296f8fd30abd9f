//! Positions, samples, covariances and ellipses on the wire.

use super::*;

/// A point in the local east-north-up frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"x_m": 120.5, "y_m": -43.0, "z_m": 100.0}))]
pub struct Position {
    /// East, m.
    pub x_m: f64,
    /// North, m.
    pub y_m: f64,
    /// Up, m: altitude above ground for a UAV, height for a source (0 on the ground).
    pub z_m: f64,
}

impl From<Point3> for Position {
    fn from(p: Point3) -> Self {
        Self {
            x_m: p.x_m,
            y_m: p.y_m,
            z_m: p.z_m,
        }
    }
}

impl From<Position> for Point3 {
    fn from(p: Position) -> Self {
        Point3::new(p.x_m, p.y_m, p.z_m)
    }
}

/// Where the UAV starts, m. Legs fly at `flight.altitude_m`, so a given `z_m` is ignored.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"x_m": -300.0, "y_m": 250.0}))]
pub struct StartPosition {
    /// East, m.
    pub x_m: f64,
    /// North, m.
    pub y_m: f64,
    /// Ignored (the session flies at `flight.altitude_m`), m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z_m: Option<f64>,
}

/// One RSSI measurement.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"position": {"x_m": 10.0, "y_m": 20.0, "z_m": 100.0}, "rssi_dbm": -71.25, "timestamp_s": 1718000000.5}))]
pub struct SampleDto {
    /// Sensor position; `z_m` is the altitude above ground and must be > 0, m.
    pub position: Position,
    /// Received signal strength, dBm.
    pub rssi_dbm: f64,
    /// Seconds since an epoch of your choice; stored, never used by the solvers, s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timestamp_s: Option<f64>,
}

impl From<SampleDto> for Sample {
    fn from(s: SampleDto) -> Self {
        Sample {
            position: s.position.into(),
            rssi_dbm: s.rssi_dbm,
            timestamp_s: s.timestamp_s,
        }
    }
}

impl From<&Sample> for SampleDto {
    fn from(s: &Sample) -> Self {
        Self {
            position: s.position.into(),
            rssi_dbm: s.rssi_dbm,
            timestamp_s: s.timestamp_s,
        }
    }
}

/// A covariance matrix of the source coordinates, m².
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"axes": ["x", "y"], "matrix_m2": [[12.5, -1.5], [-1.5, 8.0]]}))]
pub struct CovarianceDto {
    /// Coordinate order of the rows and columns: `["x", "y"]` or `["x", "y", "z"]`.
    pub axes: Vec<String>,
    /// Symmetric matrix, rows in `axes` order, m².
    pub matrix_m2: Vec<Vec<f64>>,
}

impl From<&Covariance> for CovarianceDto {
    fn from(c: &Covariance) -> Self {
        let axes = ["x", "y", "z"]
            .iter()
            .take(c.dims)
            .map(|a| (*a).to_owned())
            .collect();
        let matrix_m2 = c
            .values_m2
            .chunks(c.dims.max(1))
            .map(<[f64]>::to_vec)
            .collect();
        Self { axes, matrix_m2 }
    }
}

/// A horizontal error ellipse centred on the estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"probability": 0.95, "semi_major_m": 9.8, "semi_minor_m": 6.1, "orientation_deg": 33.0}))]
pub struct ErrorEllipseDto {
    /// Probability that the ellipse holds the source (0.95).
    pub probability: f64,
    /// Semi-major axis, m.
    pub semi_major_m: f64,
    /// Semi-minor axis, m.
    pub semi_minor_m: f64,
    /// Direction of the major axis, degrees counter-clockwise from east.
    pub orientation_deg: f64,
}

impl From<&ErrorEllipse> for ErrorEllipseDto {
    fn from(e: &ErrorEllipse) -> Self {
        Self {
            probability: e.probability,
            semi_major_m: e.semi_major_m,
            semi_minor_m: e.semi_minor_m,
            orientation_deg: e.orientation_deg,
        }
    }
}
