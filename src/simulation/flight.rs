//! A closed-loop flight: a session guiding a virtual UAV through a world.

use serde::{Deserialize, Serialize};

use rssi_core::geometry::{Point3, Sample};
use rssi_core::session::{LegError, LegOutcome, Session, SessionStatus};

use super::trial::RealisticTrial;
use super::world::World;

/// The record of a closed-loop flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlightRecord {
    pub legs: Vec<Vec<Sample>>,
    pub outcomes: Vec<LegOutcome>,
    pub final_estimate: Option<Point3>,
    pub final_error_m: Option<f64>,
    pub status: SessionStatus,
}

/// Fly `session` in `world` until it stops: each leg from where the last one
/// ended to the waypoint the session returned.
pub fn fly_closed_loop(session: &mut Session, world: &mut World) -> Result<FlightRecord, LegError> {
    let spacing = session.config().planner.sample_spacing_m;
    let mut position = session.start();
    let mut legs = Vec::new();
    while let (SessionStatus::Active, Some(waypoint)) = (session.status(), session.next_waypoint())
    {
        let samples = world.fly_leg(&position, &waypoint, spacing);
        session.ingest_leg(&samples)?;
        position = waypoint;
        legs.push(samples);
    }
    Ok(FlightRecord::of(session, world, legs))
}

impl FlightRecord {
    /// The record of `legs` flown by `session` in `world`.
    fn of(session: &Session, world: &World, legs: Vec<Vec<Sample>>) -> Self {
        let final_estimate = session.last_outcome().map(|o| o.estimate);
        Self {
            legs,
            outcomes: session.outcomes().to_vec(),
            final_estimate,
            final_error_m: final_estimate.map(|e| e.distance_m(&world.config().source)),
            status: session.status(),
        }
    }
}

/// Fly a realistic trial: the closed loop when the session plans, else the
/// trial's pre-planned legs in order (the session's waypoints are not
/// followed) until the route ends or the session stops.
pub fn fly_realistic(
    session: &mut Session,
    world: &mut World,
    trial: &RealisticTrial,
) -> Result<FlightRecord, LegError> {
    let Some(route) = &trial.route else {
        return fly_closed_loop(session, world);
    };
    let mut legs = Vec::new();
    for leg in route {
        if session.status() != SessionStatus::Active {
            break;
        }
        let samples = world.fly_hovers(leg);
        session.ingest_leg(&samples)?;
        legs.push(samples);
    }
    Ok(FlightRecord::of(session, world, legs))
}
