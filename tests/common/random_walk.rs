//! A random walk of straight 100 m legs at 100 m altitude, as the agreement
//! and efficiency tests fly it: shared by tests/batch_agreement.rs and
//! tests/core_efficiency.rs (included with `#[path]`).

use rssi_core::geometry::{Point3, Sample};
use rssi_core::rng::SeededRng;
use rssi_locator::simulation::World;

/// `legs` legs of 100 m in random directions from a random start within
/// ±500 m, a sample every 10 m, flown in `world`.
pub fn random_walk(world: &mut World, rng: &mut SeededRng, legs: usize) -> Vec<Sample> {
    let mut at = Point3::new(
        rng.uniform_in(-500.0, 500.0),
        rng.uniform_in(-500.0, 500.0),
        100.0,
    );
    let mut samples = Vec::new();
    for _ in 0..legs {
        let h = rng.uniform_in(0.0, std::f64::consts::TAU);
        let to = Point3::new(at.x_m + 100.0 * h.cos(), at.y_m + 100.0 * h.sin(), 100.0);
        samples.extend(world.fly_leg(&at, &to, 10.0));
        at = to;
    }
    samples
}
