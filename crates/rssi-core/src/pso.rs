//! Particle swarm optimisation in a box (docs/METHOD.md §2).

use serde::{Deserialize, Serialize};

use super::config::PsoConfig;
use super::rng::SeededRng;

/// Why the swarm stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PsoStop {
    MaxIterations,
    Stagnation,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PsoReport {
    pub best: Vec<f64>,
    pub cost: f64,
    pub iterations: usize,
    pub evaluations: usize,
    pub stop: PsoStop,
}

/// What the swarm minimises: one point at a time, and a whole swarm at once.
pub trait SwarmCost {
    fn cost(&self, x: &[f64]) -> f64;

    /// [`Self::cost`] of every particle of `positions` (`dims` values each)
    /// into `out`, in order. A cost that evaluates several points side by
    /// side overrides it (each point's cost must have its bits from `cost`).
    fn costs(&self, positions: &[f64], dims: usize, out: &mut [f64]) {
        for (x, c) in positions.chunks_exact(dims).zip(out.iter_mut()) {
            *c = self.cost(x);
        }
    }
}

impl<F: Fn(&[f64]) -> f64> SwarmCost for F {
    fn cost(&self, x: &[f64]) -> f64 {
        self(x)
    }
}

/// Minimise `cost` over the box `[lower, upper]` (per axis; an axis with
/// `lower == upper` is held fixed). A non-finite cost counts as +∞.
///
/// Each iteration moves every particle (the random draws in particle
/// order), then evaluates the whole swarm ([`SwarmCost::costs`]): no move
/// reads another particle's cost of the same iteration, so this is the
/// move-evaluate order of one particle after the other.
pub fn minimise<C: SwarmCost>(
    cost: C,
    lower: &[f64],
    upper: &[f64],
    config: &PsoConfig,
    rng: &mut SeededRng,
) -> PsoReport {
    let dims = lower.len();
    if dims == 0 {
        // Nothing to search: the one point there is.
        return PsoReport {
            best: Vec::new(),
            cost: finite(cost.cost(&[])),
            iterations: 0,
            evaluations: 1,
            stop: PsoStop::MaxIterations,
        };
    }
    let width: Vec<f64> = lower.iter().zip(upper).map(|(lo, hi)| hi - lo).collect();
    let v_max: Vec<f64> = width
        .iter()
        .map(|w| w * config.max_velocity_fraction)
        .collect();
    let n = config.particles.max(1);

    // One flat array per swarm quantity, particle `i` at `i·dims..(i+1)·dims`.
    let mut positions: Vec<f64> = Vec::with_capacity(n * dims);
    let mut velocities: Vec<f64> = Vec::with_capacity(n * dims);
    for _ in 0..n {
        for (lo, hi) in lower.iter().zip(upper) {
            positions.push(rng.uniform_in(*lo, *hi));
        }
        for w in &width {
            let v0 = w * config.initial_velocity_fraction;
            velocities.push(rng.uniform_in(-v0, v0));
        }
    }
    let mut personal_best = positions.clone();
    let mut personal_cost = vec![0.0; n];
    cost.costs(&positions, dims, &mut personal_cost);
    for c in &mut personal_cost {
        *c = finite(*c);
    }
    let mut fresh_cost = vec![0.0; n];
    let mut evaluations = n;
    let mut best_index = argmin(&personal_cost);
    let mut global_best = particle(&personal_best, best_index, dims).to_vec();
    let mut global_cost = personal_cost[best_index];

    let mut stalled = 0;
    let mut iterations = 0;
    let mut stop = PsoStop::MaxIterations;
    while iterations < config.max_iterations {
        if crate::cancel::cancelled() {
            break;
        }
        iterations += 1;
        let previous = global_cost;
        let particles = positions
            .chunks_exact_mut(dims)
            .zip(velocities.chunks_exact_mut(dims))
            .zip(personal_best.chunks_exact(dims));
        for ((position, velocity), best) in particles {
            let axes = position
                .iter_mut()
                .zip(velocity.iter_mut())
                .zip(best.iter())
                .zip(global_best.iter().zip(&v_max))
                .zip(lower.iter().zip(upper));
            for ((((x, v), own), (global, v_max)), (lo, hi)) in axes {
                let r1 = rng.uniform();
                let r2 = rng.uniform();
                let mut step = config.inertia * *v
                    + config.cognitive * r1 * (own - *x)
                    + config.social * r2 * (global - *x);
                step = step.clamp(-v_max, *v_max);
                let mut next = *x + step;
                if next < *lo || next > *hi {
                    next = next.clamp(*lo, *hi);
                    step = 0.0;
                }
                *x = next;
                *v = step;
            }
        }
        cost.costs(&positions, dims, &mut fresh_cost);
        evaluations += n;
        let bests = personal_best
            .chunks_exact_mut(dims)
            .zip(personal_cost.iter_mut())
            .zip(positions.chunks_exact(dims).zip(&fresh_cost));
        for ((best, best_cost), (position, c)) in bests {
            let c = finite(*c);
            if c < *best_cost {
                *best_cost = c;
                best.copy_from_slice(position);
            }
        }
        best_index = argmin(&personal_cost);
        if personal_cost[best_index] < global_cost {
            global_cost = personal_cost[best_index];
            global_best.copy_from_slice(particle(&personal_best, best_index, dims));
        }
        let improved =
            previous - global_cost > config.stall_rel_tol * previous.abs().max(f64::MIN_POSITIVE);
        stalled = if improved { 0 } else { stalled + 1 };
        if stalled >= config.stall_iterations {
            stop = PsoStop::Stagnation;
            break;
        }
    }
    PsoReport {
        best: global_best,
        cost: global_cost,
        iterations,
        evaluations,
        stop,
    }
}

/// A cost, with a non-finite one counted as +∞.
fn finite(c: f64) -> f64 {
    if c.is_finite() { c } else { f64::INFINITY }
}

/// Particle `i` of a flat swarm array.
fn particle(values: &[f64], i: usize, dims: usize) -> &[f64] {
    &values[i * dims..(i + 1) * dims]
}

fn argmin(values: &[f64]) -> usize {
    let mut best = 0;
    for (i, v) in values.iter().enumerate() {
        if *v < values[best] {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rastrigin: global minimum 0 at the origin, a local minimum at every integer point.
    fn rastrigin(x: &[f64]) -> f64 {
        10.0 * x.len() as f64
            + x.iter()
                .map(|v| v * v - 10.0 * (std::f64::consts::TAU * v).cos())
                .sum::<f64>()
    }

    #[test]
    fn a_cancelled_swarm_stops_after_the_iteration_it_was_cancelled_in() {
        use crate::cancel::{CancelFlag, with_cancel};
        use std::cell::Cell;
        let cfg = PsoConfig {
            particles: 10,
            max_iterations: 1_000,
            stall_iterations: 1_000,
            ..PsoConfig::default()
        };
        let flag = CancelFlag::new();
        let calls = Cell::new(0);
        let cost = |x: &[f64]| {
            calls.set(calls.get() + 1);
            // 10 evaluations to start, then 10 per iteration: the 35th is in iteration 3.
            if calls.get() == 35 {
                flag.cancel();
            }
            rastrigin(x)
        };
        let mut rng = SeededRng::from_seed(1);
        let r = with_cancel(&flag, || {
            minimise(cost, &[-5.12, -5.12], &[5.12, 5.12], &cfg, &mut rng)
        });
        assert_eq!(r.iterations, 3);
        assert_eq!(r.evaluations, 40);
        // Without a flag the same swarm runs on (the check changes nothing else).
        let mut rng = SeededRng::from_seed(1);
        let free = minimise(rastrigin, &[-5.12, -5.12], &[5.12, 5.12], &cfg, &mut rng);
        assert!(free.iterations > 3, "{}", free.iterations);
    }

    #[test]
    fn finds_global_minimum_of_rastrigin_in_most_seeds() {
        let cfg = PsoConfig {
            particles: 60,
            max_iterations: 300,
            stall_iterations: 60,
            ..PsoConfig::default()
        };
        let mut hits = 0;
        for seed in 0..20 {
            let mut rng = SeededRng::from_seed(seed);
            let r = minimise(rastrigin, &[-5.12, -5.12], &[5.12, 5.12], &cfg, &mut rng);
            if r.best.iter().all(|v| v.abs() < 0.05) && r.cost < 0.5 {
                hits += 1;
            }
        }
        // Local minima of 2-D Rastrigin cost ≥ 1; the swarm must find the origin nearly always.
        assert!(hits >= 18, "global minimum found in {hits}/20 seeds");
    }

    #[test]
    fn respects_box_and_fixed_axes() {
        // Minimum of (x−10)² lies outside [−1, 1]: the swarm must stop at the wall.
        let mut rng = SeededRng::from_seed(3);
        let r = minimise(
            |x: &[f64]| (x[0] - 10.0).powi(2) + x[1].powi(2),
            &[-1.0, 2.0],
            &[1.0, 2.0],
            &PsoConfig::default(),
            &mut rng,
        );
        assert!((r.best[0] - 1.0).abs() < 1e-9, "{:?}", r.best);
        assert_eq!(r.best[1], 2.0);
    }

    #[test]
    fn deterministic_from_seed_and_stops_on_stagnation() {
        let f = |x: &[f64]| x[0].powi(2) + x[1].powi(2);
        let cfg = PsoConfig::default();
        let a = minimise(
            f,
            &[-5.0, -5.0],
            &[5.0, 5.0],
            &cfg,
            &mut SeededRng::from_seed(9),
        );
        let b = minimise(
            f,
            &[-5.0, -5.0],
            &[5.0, 5.0],
            &cfg,
            &mut SeededRng::from_seed(9),
        );
        assert_eq!(a, b);
        let flat = minimise(
            |_: &[f64]| 1.0,
            &[-5.0, -5.0],
            &[5.0, 5.0],
            &cfg,
            &mut SeededRng::from_seed(9),
        );
        assert_eq!(flat.stop, PsoStop::Stagnation);
        assert_eq!(flat.iterations, cfg.stall_iterations);
    }
}
