//! The paper's comparison methods (docs/METHOD.md §6): RSSI-difference
//! trilateration and the (iterative) weighted centroid. Single-shot PSO-LM is
//! [`crate::leg::estimate_leg`] on the first leg alone.

use super::config::{BaselineConfig, ChannelConfig};
use super::geometry::{Point3, RegionOfInterest, Sample};
use super::leg::mean_altitude_m;

/// Centroid of the sample positions weighted by received power in mW
/// (`10^(R/10)`, scaled by the strongest sample to stay finite), on the
/// ground plane `z_fixed_m`.
pub fn weighted_centroid(samples: &[Sample], z_fixed_m: f64) -> Option<Point3> {
    let strongest = samples
        .iter()
        .map(|s| s.rssi_dbm)
        .fold(f64::NEG_INFINITY, f64::max);
    if !strongest.is_finite() {
        return None;
    }
    let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for s in samples {
        let w = 10f64.powf((s.rssi_dbm - strongest) / 10.0);
        sw += w;
        sx += w * s.position.x_m;
        sy += w * s.position.y_m;
    }
    (sw > 0.0).then(|| Point3::new(sx / sw, sy / sw, z_fixed_m))
}

/// `α|x|² − 2β·x + γ = 0` in the horizontal plane: the Apollonius locus of
/// points whose distance ratio to two samples is fixed.
#[derive(Debug, Clone, Copy)]
struct Locus {
    alpha: f64,
    beta: [f64; 2],
    gamma: f64,
}

impl Locus {
    /// Points `x` (height `z`) with `‖x − p_b‖ = ρ‖x − p_a‖`.
    fn new(a: &Point3, b: &Point3, rho: f64, z: f64) -> Self {
        let r2 = rho * rho;
        let ha2 = (z - a.z_m).powi(2);
        let hb2 = (z - b.z_m).powi(2);
        Self {
            alpha: 1.0 - r2,
            beta: [b.x_m - r2 * a.x_m, b.y_m - r2 * a.y_m],
            gamma: b.x_m.powi(2) + b.y_m.powi(2) + hb2 - r2 * (a.x_m.powi(2) + a.y_m.powi(2) + ha2),
        }
    }
}

/// Intersections of two loci: eliminate `|x|²` to get a line, then intersect
/// it with the locus of larger `|α|`. Without a real intersection the point of
/// the line nearest that circle is returned (the least-squares meeting point).
fn intersect(l1: &Locus, l2: &Locus, unity_tol: f64) -> Vec<[f64; 2]> {
    let n = [
        2.0 * (l2.alpha * l1.beta[0] - l1.alpha * l2.beta[0]),
        2.0 * (l2.alpha * l1.beta[1] - l1.alpha * l2.beta[1]),
    ];
    let c = l2.alpha * l1.gamma - l1.alpha * l2.gamma;
    let nn = n[0] * n[0] + n[1] * n[1];
    if nn <= f64::MIN_POSITIVE {
        return Vec::new();
    }
    let x0 = [n[0] * c / nn, n[1] * c / nn];
    let norm = nn.sqrt();
    let u = [-n[1] / norm, n[0] / norm];
    let circle = if l1.alpha.abs() >= l2.alpha.abs() {
        l1
    } else {
        l2
    };
    if circle.alpha.abs() < unity_tol {
        // Both loci are lines (ratios of one): their meeting point is x0 only if
        // they are the same line; no usable intersection otherwise.
        return Vec::new();
    }
    let bu = circle.beta[0] * u[0] + circle.beta[1] * u[1];
    let const_term = circle.alpha * (x0[0] * x0[0] + x0[1] * x0[1])
        - 2.0 * (circle.beta[0] * x0[0] + circle.beta[1] * x0[1])
        + circle.gamma;
    let disc = bu * bu - circle.alpha * const_term;
    let at = |t: f64| [x0[0] + t * u[0], x0[1] + t * u[1]];
    if disc < 0.0 {
        return vec![at(bu / circle.alpha)];
    }
    let root = disc.sqrt();
    vec![
        at((bu + root) / circle.alpha),
        at((bu - root) / circle.alpha),
    ]
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// RSSI-difference trilateration (ref. b9 of the paper): every triple of
/// samples gives two distance ratios, i.e. two Apollonius circles on the
/// source's plane; their intersections inside the ROI are the triple's
/// solutions (the one nearer `prior` when given and there are two); the
/// estimate is the coordinate-wise median of all triples' solutions.
pub fn trilateration(
    samples: &[Sample],
    channel: &ChannelConfig,
    roi: &RegionOfInterest,
    config: &BaselineConfig,
    prior: Option<&Point3>,
) -> Option<Point3> {
    let n = samples.len();
    if n < 3 {
        return None;
    }
    let kappa = channel.kappa_db(mean_altitude_m(samples));
    let z = roi.z_min_m;
    let total = n * (n - 1) * (n - 2) / 6;
    let stride = total.div_ceil(config.max_triples.max(1)).max(1);
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    // Triples in lexicographic order, numbered from 0; every `stride`-th is
    // used. `visited` counts the triples before the current (a, b) run, so
    // the runs are skipped arithmetically instead of enumerated.
    let mut visited = 0usize;
    for a in 0..n {
        for b in a + 1..n {
            let run = n - b - 1;
            let first = (stride - visited % stride) % stride;
            visited += run;
            for c in (b + 1 + first..n).step_by(stride) {
                let (sa, sb, sc) = (&samples[a], &samples[b], &samples[c]);
                let rho_b = 10f64.powf((sa.rssi_dbm - sb.rssi_dbm) / kappa);
                let rho_c = 10f64.powf((sa.rssi_dbm - sc.rssi_dbm) / kappa);
                let l1 = Locus::new(&sa.position, &sb.position, rho_b, z);
                let l2 = Locus::new(&sa.position, &sc.position, rho_c, z);
                let mut points: Vec<Point3> = intersect(&l1, &l2, config.ratio_unity_tol)
                    .into_iter()
                    .map(|p| Point3::new(p[0], p[1], z))
                    .filter(|p| p.is_finite() && roi.contains_horizontal(p))
                    .collect();
                if let (Some(prior), 2) = (prior, points.len()) {
                    let keep = if points[0].horizontal_distance_m(prior)
                        <= points[1].horizontal_distance_m(prior)
                    {
                        0
                    } else {
                        1
                    };
                    points = vec![points[keep]];
                }
                for p in points {
                    xs.push(p.x_m);
                    ys.push(p.y_m);
                }
            }
        }
    }
    if xs.is_empty() {
        return None;
    }
    Some(Point3::new(median(&mut xs), median(&mut ys), z))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples_around(
        source: &Point3,
        channel: &ChannelConfig,
        positions: &[(f64, f64)],
    ) -> Vec<Sample> {
        positions
            .iter()
            .map(|&(x, y)| {
                let p = Point3::new(x, y, 100.0);
                Sample::new(p, channel.mean_rssi_dbm(-20.0, source, &p))
            })
            .collect()
    }

    #[test]
    fn trilateration_recovers_noise_free_source_from_a_bent_path() {
        let ch = ChannelConfig::default();
        let roi = RegionOfInterest::ground(-625.0, 625.0, -625.0, 625.0);
        let source = Point3::new(120.0, -80.0, 0.0);
        let mut pos = Vec::new();
        for k in 0..=10 {
            pos.push((-200.0 + 10.0 * k as f64, 50.0));
        }
        for k in 1..=10 {
            pos.push((-100.0, 50.0 + 10.0 * k as f64));
        }
        let s = samples_around(&source, &ch, &pos);
        let est = trilateration(&s, &ch, &roi, &BaselineConfig::default(), None).unwrap();
        assert!(est.horizontal_distance_m(&source) < 0.01, "{est:?}");
    }

    #[test]
    fn weighted_centroid_lies_toward_the_strongest_samples() {
        let ch = ChannelConfig::default();
        let source = Point3::new(0.0, 0.0, 0.0);
        let s = samples_around(
            &source,
            &ch,
            &[(-300.0, 10.0), (-50.0, 10.0), (200.0, 10.0)],
        );
        let c = weighted_centroid(&s, 0.0).unwrap();
        // The middle sample is by far the strongest: the centroid is pulled to it.
        assert!(
            c.x_m > -300.0 && c.x_m < 200.0 && (c.x_m + 50.0).abs() < 60.0,
            "{c:?}"
        );
        // Equal RSSI: plain centroid.
        let flat: Vec<Sample> = s.iter().map(|x| Sample::new(x.position, -60.0)).collect();
        let c = weighted_centroid(&flat, 0.0).unwrap();
        assert!((c.x_m - (-50.0)).abs() < 1e-9 && (c.y_m - 10.0).abs() < 1e-9);
    }
}
