//! A closed square flight, the sample path of the batch estimator's tests
//! (included with `#[path]` by tests/core_efficiency.rs and tests/core_robust.rs).

use rssi_core::geometry::{Point3, Sample};
use rssi_locator::simulation::World;

/// A closed square of side `2·half_m` at `altitude_m` around `centre`, flown
/// in `world` with a sample every 10 m (each corner sampled once).
pub fn square(world: &mut World, centre: &Point3, half_m: f64, altitude_m: f64) -> Vec<Sample> {
    let corners = [
        (-1.0, -1.0),
        (1.0, -1.0),
        (1.0, 1.0),
        (-1.0, 1.0),
        (-1.0, -1.0),
    ];
    let corner = |(dx, dy): (f64, f64)| {
        Point3::new(
            centre.x_m + half_m * dx,
            centre.y_m + half_m * dy,
            altitude_m,
        )
    };
    let mut samples: Vec<Sample> = Vec::new();
    for w in corners.windows(2) {
        let mut side = world.fly_leg(&corner(w[0]), &corner(w[1]), 10.0);
        if !samples.is_empty() {
            side.remove(0); // the corner was sampled at the end of the previous side
        }
        samples.extend(side);
    }
    samples
}
