//! Positions, samples, the region of interest and covariance helpers.
//!
//! Frame: local east-north-up, metres. `z_m` of a sample is its altitude above
//! the ground; `z_m` of a source is its height (0 for a ground source).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

/// A point in the local ENU frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Point3 {
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
}

impl Point3 {
    pub const fn new(x_m: f64, y_m: f64, z_m: f64) -> Self {
        Self { x_m, y_m, z_m }
    }

    pub fn distance_m(&self, other: &Point3) -> f64 {
        ((self.x_m - other.x_m).powi(2)
            + (self.y_m - other.y_m).powi(2)
            + (self.z_m - other.z_m).powi(2))
        .sqrt()
    }

    pub fn horizontal_distance_m(&self, other: &Point3) -> f64 {
        (self.x_m - other.x_m).hypot(self.y_m - other.y_m)
    }

    pub fn is_finite(&self) -> bool {
        self.x_m.is_finite() && self.y_m.is_finite() && self.z_m.is_finite()
    }

    /// The first `dims` coordinates (2: x, y; 3: x, y, z) as a vector.
    pub fn to_vector(&self, dims: usize) -> DVector<f64> {
        let all = [self.x_m, self.y_m, self.z_m];
        DVector::from_iterator(dims, all.into_iter().take(dims))
    }

    /// Inverse of [`Point3::to_vector`]; a 2-D vector takes `z_fixed_m` as its height.
    pub fn from_vector(v: &DVector<f64>, z_fixed_m: f64) -> Self {
        Self {
            x_m: v[0],
            y_m: v[1],
            z_m: if v.len() > 2 { v[2] } else { z_fixed_m },
        }
    }
}

/// Sample positions of a leg from `from` to `to`: every `spacing_m`, both ends included.
pub fn leg_positions(from: &Point3, to: &Point3, spacing_m: f64) -> Vec<Point3> {
    let length = from.distance_m(to);
    let intervals = ((length / spacing_m).round() as usize).max(1);
    (0..=intervals)
        .map(|k| {
            let t = k as f64 / intervals as f64;
            Point3::new(
                from.x_m + t * (to.x_m - from.x_m),
                from.y_m + t * (to.y_m - from.y_m),
                from.z_m + t * (to.z_m - from.z_m),
            )
        })
        .collect()
}

/// One RSSI measurement: where the UAV was and what it received.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Sensor position; `z_m` is the altitude above ground (must be > 0).
    pub position: Point3,
    pub rssi_dbm: f64,
    /// Seconds since an epoch the caller chooses; carried, never used by the solvers.
    #[serde(default)]
    pub timestamp_s: Option<f64>,
}

impl Sample {
    pub const fn new(position: Point3, rssi_dbm: f64) -> Self {
        Self {
            position,
            rssi_dbm,
            timestamp_s: None,
        }
    }
}

/// The search box: where the source may be and where the UAV may fly.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    pub x_min_m: f64,
    pub x_max_m: f64,
    pub y_min_m: f64,
    pub y_max_m: f64,
    /// Lowest source height; equal to `z_max_m` (default 0) for a ground source, 2-D search.
    pub z_min_m: f64,
    pub z_max_m: f64,
}

impl RegionOfInterest {
    /// A ground-level box `[x_min, x_max] × [y_min, y_max]`.
    pub const fn ground(x_min_m: f64, x_max_m: f64, y_min_m: f64, y_max_m: f64) -> Self {
        Self {
            x_min_m,
            x_max_m,
            y_min_m,
            y_max_m,
            z_min_m: 0.0,
            z_max_m: 0.0,
        }
    }

    /// Number of unknown source coordinates: 2 when the height is fixed, else 3.
    pub fn search_dims(&self) -> usize {
        if self.z_max_m > self.z_min_m { 3 } else { 2 }
    }

    /// Lower and upper bounds of the search coordinates.
    pub fn bounds(&self) -> (Vec<f64>, Vec<f64>) {
        let mut lo = vec![self.x_min_m, self.y_min_m];
        let mut hi = vec![self.x_max_m, self.y_max_m];
        if self.search_dims() == 3 {
            lo.push(self.z_min_m);
            hi.push(self.z_max_m);
        }
        (lo, hi)
    }

    pub fn contains_horizontal(&self, p: &Point3) -> bool {
        (self.x_min_m..=self.x_max_m).contains(&p.x_m)
            && (self.y_min_m..=self.y_max_m).contains(&p.y_m)
    }

    /// Whether `p` lies on the horizontal boundary of the box (within 1 mm).
    pub fn on_horizontal_edge(&self, p: &Point3) -> bool {
        const EDGE_TOLERANCE_M: f64 = 1e-3;
        (p.x_m - self.x_min_m).abs() < EDGE_TOLERANCE_M
            || (p.x_m - self.x_max_m).abs() < EDGE_TOLERANCE_M
            || (p.y_m - self.y_min_m).abs() < EDGE_TOLERANCE_M
            || (p.y_m - self.y_max_m).abs() < EDGE_TOLERANCE_M
    }

    /// `p` moved to the nearest point of the box (height clamped to the z range).
    pub fn clamp(&self, p: &Point3) -> Point3 {
        Point3::new(
            p.x_m.clamp(self.x_min_m, self.x_max_m),
            p.y_m.clamp(self.y_min_m, self.y_max_m),
            p.z_m.clamp(self.z_min_m, self.z_max_m),
        )
    }

    /// Horizontal distance from `p` to the box, m (0 inside).
    pub fn horizontal_distance_outside_m(&self, p: &Point3) -> f64 {
        let dx = (self.x_min_m - p.x_m).max(p.x_m - self.x_max_m).max(0.0);
        let dy = (self.y_min_m - p.y_m).max(p.y_m - self.y_max_m).max(0.0);
        dx.hypot(dy)
    }

    /// Length of the box's horizontal diagonal, m.
    pub fn horizontal_diagonal_m(&self) -> f64 {
        (self.x_max_m - self.x_min_m).hypot(self.y_max_m - self.y_min_m)
    }

    pub fn centre(&self) -> Point3 {
        Point3::new(
            0.5 * (self.x_min_m + self.x_max_m),
            0.5 * (self.y_min_m + self.y_max_m),
            0.5 * (self.z_min_m + self.z_max_m),
        )
    }
}

/// A symmetric covariance matrix of the source coordinates, m², row-major.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Covariance {
    pub dims: usize,
    pub values_m2: Vec<f64>,
}

impl Covariance {
    pub fn from_matrix(m: &DMatrix<f64>) -> Self {
        let sym = 0.5 * (m + m.transpose());
        Self {
            dims: m.nrows(),
            values_m2: sym.transpose().iter().copied().collect(),
        }
    }

    pub fn to_matrix(&self) -> DMatrix<f64> {
        DMatrix::from_row_slice(self.dims, self.dims, &self.values_m2)
    }

    pub fn is_finite(&self) -> bool {
        self.values_m2.iter().all(|v| v.is_finite())
    }

    /// The horizontal (x, y) 2×2 block.
    pub fn horizontal(&self) -> [[f64; 2]; 2] {
        let m = self.to_matrix();
        [[m[(0, 0)], m[(0, 1)]], [m[(1, 0)], m[(1, 1)]]]
    }

    /// Root of the horizontal trace: the RMS horizontal error this covariance implies, m.
    pub fn horizontal_rms_m(&self) -> f64 {
        let h = self.horizontal();
        (h[0][0] + h[1][1]).max(0.0).sqrt()
    }

    /// The horizontal error ellipse holding the true source with `probability`.
    pub fn error_ellipse(&self, probability: f64) -> ErrorEllipse {
        let h = self.horizontal();
        let (a, b, c) = (h[0][0], h[0][1], h[1][1]);
        let mean = 0.5 * (a + c);
        let diff = 0.5 * (a - c);
        let root = diff.hypot(b);
        let lambda_major = (mean + root).max(0.0);
        let lambda_minor = (mean - root).max(0.0);
        let scale = chi_square_2d(probability);
        let orientation_rad = 0.5 * (2.0 * b).atan2(a - c);
        ErrorEllipse {
            probability,
            semi_major_m: (scale * lambda_major).sqrt(),
            semi_minor_m: (scale * lambda_minor).sqrt(),
            orientation_deg: orientation_rad.to_degrees(),
        }
    }
}

/// The `probability` quantile of the χ² distribution with 2 degrees of
/// freedom (`P(χ² ≤ s) = 1 − exp(−s/2)`): the squared Mahalanobis radius of
/// a horizontal region holding a Gaussian error with that probability.
pub fn chi_square_2d(probability: f64) -> f64 {
    -2.0 * (1.0 - probability).ln()
}

/// `P(χ²₂ ≤ m)`, the inverse of [`chi_square_2d`]: the mass of a bivariate
/// Gaussian within Mahalanobis distance² `m` of its mean.
pub fn chi_square_2d_probability(m: f64) -> f64 {
    1.0 - (-0.5 * m).exp()
}

/// A horizontal confidence ellipse centred on an estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrorEllipse {
    /// Probability that the ellipse contains the source (0.95 in reports).
    pub probability: f64,
    pub semi_major_m: f64,
    pub semi_minor_m: f64,
    /// Angle of the major axis from east (x), counter-clockwise, degrees.
    pub orientation_deg: f64,
}

impl ErrorEllipse {
    /// The ellipse centred at `centre` as a closed ring of `vertices` points
    /// (the first repeated at the end), counter-clockwise seen from above,
    /// at the centre's height.
    pub fn ring(&self, centre: &Point3, vertices: usize) -> Vec<Point3> {
        let (s, c) = self.orientation_deg.to_radians().sin_cos();
        let vertices = vertices.max(3);
        let mut ring: Vec<Point3> = (0..vertices)
            .map(|k| {
                let t = std::f64::consts::TAU * k as f64 / vertices as f64;
                let (u, v) = (self.semi_major_m * t.cos(), self.semi_minor_m * t.sin());
                // Major axis along (c, s), minor along it turned 90° counter-clockwise.
                Point3::new(
                    centre.x_m + c * u - s * v,
                    centre.y_m + s * u + c * v,
                    centre.z_m,
                )
            })
            .collect();
        ring.push(ring[0]);
        ring
    }

    /// Whether `point` lies inside the ellipse centred at `centre` (horizontal only).
    pub fn contains(&self, centre: &Point3, point: &Point3) -> bool {
        let (s, c) = self.orientation_deg.to_radians().sin_cos();
        let dx = point.x_m - centre.x_m;
        let dy = point.y_m - centre.y_m;
        let u = c * dx + s * dy;
        let v = -s * dx + c * dy;
        let a = self.semi_major_m.max(f64::MIN_POSITIVE);
        let b = self.semi_minor_m.max(f64::MIN_POSITIVE);
        (u / a).powi(2) + (v / b).powi(2) <= 1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_chi_square_probability_inverts_the_quantile() {
        for p in [0.05, 0.5, 0.95, 0.999] {
            let m = chi_square_2d(p);
            assert!((chi_square_2d_probability(m) - p).abs() < 1e-12, "{p}");
        }
        // The 95 % quantile in closed form, and no mass at the centre.
        assert!((chi_square_2d(0.95) - 5.991_464_547_107_979).abs() < 1e-12);
        assert_eq!(chi_square_2d_probability(0.0), 0.0);
    }

    #[test]
    fn ellipse_of_diagonal_covariance() {
        let cov = Covariance::from_matrix(&DMatrix::from_row_slice(2, 2, &[9.0, 0.0, 0.0, 4.0]));
        let e = cov.error_ellipse(0.95);
        let k = (-2.0 * 0.05f64.ln()).sqrt(); // 2.4477
        assert!((e.semi_major_m - 3.0 * k).abs() < 1e-12);
        assert!((e.semi_minor_m - 2.0 * k).abs() < 1e-12);
        assert!(e.orientation_deg.abs() < 1e-12);
        let c = Point3::default();
        assert!(e.contains(&c, &Point3::new(3.0 * k - 1e-6, 0.0, 0.0)));
        assert!(!e.contains(&c, &Point3::new(0.0, 2.0 * k + 1e-6, 0.0)));
    }

    #[test]
    fn ellipse_of_rotated_covariance() {
        // Major axis along the diagonal x = y.
        let cov = Covariance::from_matrix(&DMatrix::from_row_slice(2, 2, &[5.0, 4.0, 4.0, 5.0]));
        let e = cov.error_ellipse(0.95);
        assert!((e.orientation_deg - 45.0).abs() < 1e-9);
        let k2 = -2.0 * 0.05f64.ln();
        assert!((e.semi_major_m.powi(2) - 9.0 * k2).abs() < 1e-9);
        assert!((e.semi_minor_m.powi(2) - k2).abs() < 1e-9);
    }
}
