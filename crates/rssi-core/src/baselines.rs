//! The paper's comparison methods (docs/METHOD.md §6): RSSI-difference
//! trilateration and the (iterative) weighted centroid. Single-shot PSO-LM is
//! [`crate::leg::estimate_leg`] on the first leg alone. Beside them, the plain
//! grid fit ([`grid_fit`]) of issue 15: the bar a fit on real flights must beat.

use super::bounded_log::{LOG10_OF_ROOT_ERROR_BOUND, log10_of_root, max_abs_log10_distance};
use super::channel::MIN_DISTANCE_M;
use super::config::{BaselineConfig, ChannelConfig};
use super::geometry::{Point3, RegionOfInterest, Sample};
use super::leg::mean_altitude_m;
use super::simd;

/// Default node spacing of [`grid_fit`], m: fine enough that the grid's
/// quantisation (at most `step/√2` from the best continuous point) is well
/// below the errors it is compared with on real flights (15–25 m).
pub const GRID_FIT_STEP_M: f64 = 5.0;

/// [`grid_fit`] refuses grids of more nodes than this (a step far too fine
/// for its box), so a careless call cannot run for minutes.
pub const GRID_FIT_MAX_NODES: usize = 4_000_000;

/// Parameters fitted by [`grid_fit`] (no parameter is estimated beyond the
/// source's horizontal position and the power term).
const GRID_FIT_PARAMETERS: usize = 3;

/// The best node of the plain grid fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridFit {
    /// The best grid node, at the ROI's lowest height.
    pub estimate: Point3,
    /// The power term `P` that fits best at that node, dBm.
    pub power_dbm: f64,
    /// `sqrt(Σ r² / (n − 3))` of the residuals at that node, dB (`n − 3`
    /// floored at 1).
    pub residual_sigma_db: f64,
}

/// The "20-line grid fit" a user writes first, and the bar to beat
/// (issue 15): the configured exponent `κ_k = κ(h_k)` at each sample's
/// altitude, i.i.d. residuals, least squares; the power term is profiled out
/// in closed form (`P* = mean_k(R_k + κ_k·log10 d_k)` at a candidate source),
/// and the cost is scanned over a regular grid of the ROI's horizontal box
/// with spacing `step_m` ([`GRID_FIT_STEP_M`] by default), nodes at
/// `x_min + i·step` up to the box's edge. No polishing, no robust loss, no
/// floor handling: it is deliberately plain. The nodes are screened first by
/// bounds on their cost from a cheaper logarithm (`GridFitScreen`) and only
/// those the bounds cannot rule out are evaluated exactly: the full scan's
/// first best node, bit for bit. `None` with fewer than three
/// samples, a step that is not a positive number, or more than
/// [`GRID_FIT_MAX_NODES`] nodes.
pub fn grid_fit(
    samples: &[Sample],
    channel: &ChannelConfig,
    roi: &RegionOfInterest,
    step_m: f64,
) -> Option<GridFit> {
    grid_fit_screened(samples, channel, roi, step_m).and_then(|(fit, _)| fit)
}

/// [`grid_fit`] and the number of nodes its screen kept for the exact
/// evaluation (`None`: refused, as [`grid_fit`]).
fn grid_fit_screened(
    samples: &[Sample],
    channel: &ChannelConfig,
    roi: &RegionOfInterest,
    step_m: f64,
) -> Option<(Option<GridFit>, usize)> {
    if samples.len() < GRID_FIT_PARAMETERS || !(step_m.is_finite() && step_m > 0.0) {
        return None;
    }
    let nodes_x = ((roi.x_max_m - roi.x_min_m) / step_m).floor() + 1.0;
    let nodes_y = ((roi.y_max_m - roi.y_min_m) / step_m).floor() + 1.0;
    if !(nodes_x.is_finite() && nodes_y.is_finite() && nodes_x * nodes_y >= 1.0)
        || nodes_x * nodes_y > GRID_FIT_MAX_NODES as f64
    {
        return None;
    }
    let (nodes_x, nodes_y) = (nodes_x as usize, nodes_y as usize);
    let nodes = GridNodes {
        x_min_m: roi.x_min_m,
        y_min_m: roi.y_min_m,
        z_m: roi.z_min_m,
        step_m,
        nodes_x,
        nodes_y,
    };
    let kappa: Vec<f64> = samples
        .iter()
        .map(|s| channel.kappa_db(s.position.z_m))
        .collect();
    // Screen every node with the bounded logarithm: a node whose cost is
    // certainly above the least certain upper bound cannot be the best.
    let (lower_bounds, least_upper) = simd::widest_lanes(ScreenNodes {
        screen: GridFitScreen::new(samples, &kappa, roi),
        nodes,
    });
    let n = samples.len() as f64;
    // Profiled cost at `p`: the residuals' sum of squares with the best power
    // term (two passes over one buffer: no cancellation on exact data),
    // evaluated exactly at the nodes the screen kept, in the scan's order,
    // so the first best node of the full scan is found with its bits.
    let mut offsets = Vec::with_capacity(samples.len());
    let mut best: Option<(f64, f64, Point3)> = None;
    let mut kept = 0;
    for i in 0..nodes_x {
        for j in 0..nodes_y {
            // Never NaN: a bound is finite or −∞, the least upper bound finite or +∞.
            if lower_bounds[i * nodes_y + j] > least_upper {
                continue;
            }
            kept += 1;
            let p = nodes.at(i, j);
            offsets.clear();
            offsets.extend(samples.iter().zip(&kappa).map(|(s, k)| {
                s.rssi_dbm + k * p.distance_m(&s.position).max(MIN_DISTANCE_M).log10()
            }));
            let power = offsets.iter().sum::<f64>() / n;
            let cost = offsets.iter().map(|o| (o - power).powi(2)).sum::<f64>();
            if cost.is_finite() && best.is_none_or(|(c, _, _)| cost < c) {
                best = Some((cost, power, p));
            }
        }
    }
    let dof = (n - GRID_FIT_PARAMETERS as f64).max(1.0);
    let fit = best.map(|(cost, power_dbm, estimate)| GridFit {
        estimate,
        power_dbm,
        residual_sigma_db: (cost / dof).sqrt(),
    });
    Some((fit, kept))
}

/// The grid fit's nodes: `x_min + i·step`, `y_min + j·step` at height `z_m`.
#[derive(Debug, Clone, Copy)]
struct GridNodes {
    x_min_m: f64,
    y_min_m: f64,
    z_m: f64,
    step_m: f64,
    nodes_x: usize,
    nodes_y: usize,
}

impl GridNodes {
    #[inline(always)]
    fn at(&self, i: usize, j: usize) -> Point3 {
        Point3::new(
            self.x_min_m + i as f64 * self.step_m,
            self.y_min_m + j as f64 * self.step_m,
            self.z_m,
        )
    }
}

/// Every node's bounds from the screen, in scan order (`i` outer, `j`
/// inner), and the least upper bound: a [`simd::Kernel`].
struct ScreenNodes {
    screen: GridFitScreen,
    nodes: GridNodes,
}

impl simd::Kernel for ScreenNodes {
    type Output = (Vec<f64>, f64);

    #[inline(always)]
    fn run(mut self) -> Self::Output {
        let mut lower_bounds = Vec::with_capacity(self.nodes.nodes_x * self.nodes.nodes_y);
        let mut least_upper = f64::INFINITY;
        for i in 0..self.nodes.nodes_x {
            for j in 0..self.nodes.nodes_y {
                let (lower, upper) = self.screen.cost_bounds(&self.nodes.at(i, j));
                lower_bounds.push(lower);
                least_upper = least_upper.min(upper);
            }
        }
        (lower_bounds, least_upper)
    }
}

/// Bounds on [`grid_fit`]'s cost at a node from [`log10_of_root`] (no
/// square root, no call to `log10`, packed into SIMD lanes).
///
/// With `o_k` the exact offsets and `õ_k` the screen's, both costs are
/// `‖P·o‖²` for the centring projection `P`, so their square roots differ by
/// at most `‖õ − o‖` plus the rounding of each evaluation: the margin adds
/// the logarithm's bound times `|κ_k|`, a few roundings of every offset and
/// of the sums, and doubles the total.
struct GridFitScreen {
    x_m: Vec<f64>,
    y_m: Vec<f64>,
    z_m: Vec<f64>,
    rssi_dbm: Vec<f64>,
    kappa_db: Vec<f64>,
    offsets: Vec<f64>,
    /// Absolute part of the margin on the square root of the cost, dB.
    margin_db: f64,
    /// Relative part of the margin on the square root of the cost.
    margin_relative: f64,
}

impl GridFitScreen {
    fn new(samples: &[Sample], kappa_db: &[f64], roi: &RegionOfInterest) -> Self {
        let n = samples.len() as f64;
        // Nodes lie in the ROI's horizontal box at its lowest height.
        let (lower, upper) = ([roi.x_min_m, roi.y_min_m], [roi.x_max_m, roi.y_max_m]);
        let rounding = 8.0 * f64::EPSILON;
        let mut offset_error_sq = 0.0;
        let mut max_offset = 0.0f64;
        for (s, k) in samples.iter().zip(kappa_db) {
            let max_abs_log =
                max_abs_log10_distance(&s.position, &lower, &upper, roi.z_min_m, MIN_DISTANCE_M);
            let size = s.rssi_dbm.abs() + k.abs() * max_abs_log;
            let e = k.abs() * LOG10_OF_ROOT_ERROR_BOUND + rounding * size;
            offset_error_sq += e * e;
            max_offset = max_offset.max(size);
        }
        let mean_rounding = n.sqrt() * (n + 1.0) * rounding * max_offset;
        Self {
            x_m: samples.iter().map(|s| s.position.x_m).collect(),
            y_m: samples.iter().map(|s| s.position.y_m).collect(),
            z_m: samples.iter().map(|s| s.position.z_m).collect(),
            rssi_dbm: samples.iter().map(|s| s.rssi_dbm).collect(),
            kappa_db: kappa_db.to_vec(),
            offsets: vec![0.0; samples.len()],
            margin_db: 2.0 * (offset_error_sq.sqrt() + 2.0 * mean_rounding),
            margin_relative: 4.0 * (n + 2.0) * rounding,
        }
    }

    /// `(lower, upper)` bounds on the exact cost at `p`; `(−∞, +∞)` where
    /// the screen's own cost is not finite. Always inlined, so that
    /// [`ScreenNodes`] compiles it for the lanes it runs on.
    #[inline(always)]
    fn cost_bounds(&mut self, p: &Point3) -> (f64, f64) {
        let min_sq = MIN_DISTANCE_M * MIN_DISTANCE_M;
        let samples = self
            .x_m
            .iter()
            .zip(&self.y_m)
            .zip(&self.z_m)
            .zip(self.rssi_dbm.iter().zip(&self.kappa_db));
        for (o, (((x, y), z), (r, k))) in self.offsets.iter_mut().zip(samples) {
            let (dx, dy, dz) = (p.x_m - x, p.y_m - y, p.z_m - z);
            let squared = (dx * dx + dy * dy + dz * dz).max(min_sq);
            *o = r + k * log10_of_root(squared);
        }
        let power = lane_sum(&self.offsets, |o| o) / self.offsets.len() as f64;
        let cost = lane_sum(&self.offsets, |o| (o - power) * (o - power));
        let root = cost.sqrt();
        let margin = self.margin_db + self.margin_relative * root;
        if !(cost.is_finite() && margin.is_finite()) {
            return (f64::NEG_INFINITY, f64::INFINITY);
        }
        ((root - margin).max(0.0).powi(2), (root + margin).powi(2))
    }
}

/// `Σ f(v)` over four interleaved partial sums (the order does not matter
/// to a bound, and four chains let the compiler pack the additions).
#[inline(always)]
fn lane_sum(values: &[f64], f: impl Fn(f64) -> f64) -> f64 {
    let mut lanes = [0.0; 4];
    let chunks = values.chunks_exact(4);
    let tail = chunks.remainder();
    for chunk in chunks {
        for (lane, v) in lanes.iter_mut().zip(chunk) {
            *lane += f(*v);
        }
    }
    (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]) + tail.iter().map(|v| f(*v)).sum::<f64>()
}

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
    use crate::rng::SeededRng;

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

    /// A ring of samples at two radii around `source`: a geometry that
    /// pins the source in every direction.
    fn ring_around(source: &Point3) -> Vec<(f64, f64)> {
        let mut pos = Vec::new();
        for radius_m in [120.0, 260.0] {
            for k in 0..24 {
                let a = k as f64 * std::f64::consts::TAU / 24.0;
                pos.push((
                    source.x_m + radius_m * a.cos(),
                    source.y_m + radius_m * a.sin(),
                ));
            }
        }
        pos
    }

    #[test]
    fn grid_fit_recovers_a_noise_free_source_on_a_node_exactly() {
        let ch = ChannelConfig::default();
        let roi = RegionOfInterest::ground(-500.0, 500.0, -500.0, 500.0);
        // On the 5 m grid: −500 + 123·5 = 115, −500 + 68·5 = −160.
        let source = Point3::new(115.0, -160.0, 0.0);
        let s = samples_around(&source, &ch, &ring_around(&source));
        let fit = grid_fit(&s, &ch, &roi, GRID_FIT_STEP_M).unwrap();
        assert!(
            fit.estimate.horizontal_distance_m(&source) < 1e-9,
            "{fit:?}"
        );
        assert!((fit.power_dbm - (-20.0)).abs() < 1e-9, "{fit:?}");
        assert!(fit.residual_sigma_db < 1e-9, "{fit:?}");
    }

    /// The grid fit's screen on AVX2 (where this processor has it) gives
    /// the baseline build's bounds, bit for bit, at every node.
    #[test]
    fn the_grid_fit_screen_has_its_bits_on_the_widest_lanes() {
        if !simd::has_wider_lanes() {
            eprintln!("this processor has no AVX2: both paths are the baseline's");
        }
        let ch = ChannelConfig::default();
        let roi = RegionOfInterest::ground(-500.0, 500.0, -500.0, 500.0);
        let mut rng = SeededRng::from_seed(77);
        let mut nodes_compared = 0;
        for trial in 0..6 {
            let source = Point3::new(
                rng.uniform_in(-400.0, 400.0),
                rng.uniform_in(-400.0, 400.0),
                0.0,
            );
            let mut s = samples_around(&source, &ch, &ring_around(&source)[..7 + 5 * trial]);
            for sample in &mut s {
                sample.rssi_dbm += 5.0 * rng.standard_normal();
            }
            let kappa: Vec<f64> = s.iter().map(|x| ch.kappa_db(x.position.z_m)).collect();
            let nodes = GridNodes {
                x_min_m: roi.x_min_m,
                y_min_m: roi.y_min_m,
                z_m: roi.z_min_m,
                step_m: 20.0,
                nodes_x: 51,
                nodes_y: 51,
            };
            let kernel = || ScreenNodes {
                screen: GridFitScreen::new(&s, &kappa, &roi),
                nodes,
            };
            let (baseline, baseline_upper) = simd::baseline_lanes(kernel());
            let (widest, widest_upper) = simd::widest_lanes(kernel());
            assert_eq!(baseline_upper.to_bits(), widest_upper.to_bits());
            assert_eq!(baseline.len(), 51 * 51);
            for (a, b) in baseline.iter().zip(&widest) {
                assert_eq!(a.to_bits(), b.to_bits(), "trial {trial}: {a} against {b}");
            }
            nodes_compared += baseline.len();
        }
        assert_eq!(nodes_compared, 6 * 51 * 51);
    }

    #[test]
    fn grid_fit_of_an_off_grid_source_ends_on_a_neighbouring_node() {
        let ch = ChannelConfig::default();
        let roi = RegionOfInterest::ground(-500.0, 500.0, -500.0, 500.0);
        let step_m = 10.0;
        for source in [
            Point3::new(3.3, 4.4, 0.0),
            Point3::new(-211.7, 87.1, 0.0),
            Point3::new(55.0, -5.0, 0.0),
        ] {
            let s = samples_around(&source, &ch, &ring_around(&source));
            let fit = grid_fit(&s, &ch, &roi, step_m).unwrap();
            let err = fit.estimate.horizontal_distance_m(&source);
            assert!(err <= step_m / 2f64.sqrt() + 1e-9, "{source:?}: {fit:?}");
            // The node lies on the grid.
            let on_grid =
                |v: f64, lo: f64| ((v - lo) / step_m - ((v - lo) / step_m).round()).abs() < 1e-9;
            assert!(
                on_grid(fit.estimate.x_m, roi.x_min_m) && on_grid(fit.estimate.y_m, roi.y_min_m)
            );
            assert!(fit.residual_sigma_db > 0.0);
        }
    }

    /// `(cost, power)` at `p` as [`grid_fit`] evaluates them exactly.
    fn exact_cost(samples: &[Sample], kappa: &[f64], p: &Point3) -> (f64, f64) {
        let offsets: Vec<f64> = samples
            .iter()
            .zip(kappa)
            .map(|(s, k)| s.rssi_dbm + k * p.distance_m(&s.position).max(MIN_DISTANCE_M).log10())
            .collect();
        let power = offsets.iter().sum::<f64>() / samples.len() as f64;
        (
            offsets.iter().map(|o| (o - power).powi(2)).sum::<f64>(),
            power,
        )
    }

    /// The full scan [`grid_fit`] screens: every node evaluated exactly.
    fn grid_fit_exhaustive(
        samples: &[Sample],
        channel: &ChannelConfig,
        roi: &RegionOfInterest,
        step_m: f64,
    ) -> Option<GridFit> {
        let nodes_x = ((roi.x_max_m - roi.x_min_m) / step_m).floor() as usize + 1;
        let nodes_y = ((roi.y_max_m - roi.y_min_m) / step_m).floor() as usize + 1;
        let kappa: Vec<f64> = samples
            .iter()
            .map(|s| channel.kappa_db(s.position.z_m))
            .collect();
        let n = samples.len() as f64;
        let mut best: Option<(f64, f64, Point3)> = None;
        for i in 0..nodes_x {
            for j in 0..nodes_y {
                let p = Point3::new(
                    roi.x_min_m + i as f64 * step_m,
                    roi.y_min_m + j as f64 * step_m,
                    roi.z_min_m,
                );
                let (cost, power) = exact_cost(samples, &kappa, &p);
                if cost.is_finite() && best.is_none_or(|(c, _, _)| cost < c) {
                    best = Some((cost, power, p));
                }
            }
        }
        let dof = (n - GRID_FIT_PARAMETERS as f64).max(1.0);
        best.map(|(cost, power_dbm, estimate)| GridFit {
            estimate,
            power_dbm,
            residual_sigma_db: (cost / dof).sqrt(),
        })
    }

    #[test]
    fn the_screened_grid_fit_returns_the_full_scans_node_with_its_bits() {
        let ch = ChannelConfig::default();
        let mut rng = SeededRng::from_seed(2027);
        let mut kept_total = 0;
        let mut nodes_total = 0;
        for trial in 0..60 {
            let half_m = rng.uniform_in(150.0, 600.0);
            let roi = RegionOfInterest::ground(-half_m, half_m, -half_m, 0.8 * half_m);
            let step_m = rng.uniform_in(4.0, 25.0);
            let source = Point3::new(
                rng.uniform_in(-1.5 * half_m, 1.5 * half_m),
                rng.uniform_in(-1.5 * half_m, 1.5 * half_m),
                0.0,
            );
            let sigma_db = [0.0, 2.0, 8.0][trial % 3];
            let count = 3 + (rng.uniform() * 60.0) as usize;
            let mut samples: Vec<Sample> = (0..count)
                .map(|_| {
                    let p = Point3::new(
                        rng.uniform_in(-half_m, half_m),
                        rng.uniform_in(-half_m, half_m),
                        rng.uniform_in(1.0, 120.0),
                    );
                    let r = ch.mean_rssi_dbm(-20.0, &source, &p) + sigma_db * rng.standard_normal();
                    Sample::new(p, r)
                })
                .collect();
            // Repeated hovers: the same spot read again.
            if trial % 4 == 0 {
                let again: Vec<Sample> = samples.iter().take(5).cloned().collect();
                samples.extend(again);
            }
            let (fit, kept) = grid_fit_screened(&samples, &ch, &roi, step_m).unwrap();
            assert_eq!(
                fit,
                grid_fit_exhaustive(&samples, &ch, &roi, step_m),
                "trial {trial}"
            );
            // The screen's contract: the exact cost lies within its bounds.
            let kappa: Vec<f64> = samples
                .iter()
                .map(|s| ch.kappa_db(s.position.z_m))
                .collect();
            let mut screen = GridFitScreen::new(&samples, &kappa, &roi);
            for _ in 0..50 {
                let p = Point3::new(
                    rng.uniform_in(roi.x_min_m, roi.x_max_m),
                    rng.uniform_in(roi.y_min_m, roi.y_max_m),
                    0.0,
                );
                let (lower, upper) = screen.cost_bounds(&p);
                let exact = exact_cost(&samples, &kappa, &p).0;
                assert!(lower <= exact && exact <= upper, "{lower} {exact} {upper}");
                assert!(
                    upper - lower <= 1e-6 * (1.0 + exact),
                    "{lower} {exact} {upper}"
                );
            }
            assert!(kept >= 1, "trial {trial}");
            kept_total += kept;
            nodes_total += (((roi.x_max_m - roi.x_min_m) / step_m).floor() as usize + 1)
                * (((roi.y_max_m - roi.y_min_m) / step_m).floor() as usize + 1);
        }
        // The screen is what makes it cheap: it leaves almost no node to the exact cost.
        assert!(
            kept_total * 1000 < nodes_total,
            "kept {kept_total} of {nodes_total}"
        );
    }

    #[test]
    fn the_screened_grid_fit_breaks_an_exact_tie_as_the_full_scan_does() {
        // Samples on the line x = 0 in a ROI symmetric about it: the nodes
        // (x, y) and (−x, y) have the same distances, bit for bit, so the
        // full scan's first best node (the one at negative x) must be kept.
        let ch = ChannelConfig::default();
        let roi = RegionOfInterest::ground(-200.0, 200.0, -200.0, 200.0);
        let source = Point3::new(60.0, 25.0, 0.0);
        let positions: Vec<(f64, f64)> = (0..12).map(|k| (0.0, -150.0 + 25.0 * k as f64)).collect();
        let samples = samples_around(&source, &ch, &positions);
        let (fit, kept) = grid_fit_screened(&samples, &ch, &roi, GRID_FIT_STEP_M).unwrap();
        let fit = fit.unwrap();
        assert_eq!(
            Some(fit),
            grid_fit_exhaustive(&samples, &ch, &roi, GRID_FIT_STEP_M)
        );
        assert_eq!(fit.estimate.x_m, -60.0, "{fit:?}");
        assert!(kept >= 2, "both mirror nodes are candidates: {kept}");
    }

    #[test]
    fn grid_fit_refuses_what_it_cannot_fit() {
        let ch = ChannelConfig::default();
        let roi = RegionOfInterest::ground(-500.0, 500.0, -500.0, 500.0);
        let source = Point3::new(0.0, 0.0, 0.0);
        let s = samples_around(&source, &ch, &ring_around(&source));
        assert!(grid_fit(&s[..2], &ch, &roi, GRID_FIT_STEP_M).is_none());
        assert!(grid_fit(&s, &ch, &roi, 0.0).is_none());
        assert!(grid_fit(&s, &ch, &roi, f64::NAN).is_none());
        assert!(grid_fit(&s, &ch, &roi, 0.1).is_none(), "100 million nodes");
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
