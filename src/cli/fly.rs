//! `rssi-locator fly`: a virtual UAV flying the simulator's world against a server.

use std::time::Duration;

use crate::client::{ApiClient, ClientError};
use crate::simulation::{Trial, World, WorldConfig};
use crate::wire::{
    EstimatorDto, LegCreate, LegOutcomeView, PlanningModeDto, Position, RegionSettings, SampleDto,
    SessionCreate, SessionStatusDto, SessionView,
};
use rssi_core::config::{PlanningMode, SessionConfig};
use rssi_core::geometry::Point3;

/// A simulated flight: the hidden truth and everything the session is created with.
#[derive(Debug, Clone, PartialEq)]
pub struct FlightSpec {
    pub uav_id: String,
    pub estimator: EstimatorDto,
    /// Half width of the square ROI centred at the origin, m.
    pub roi_half_width_m: f64,
    /// Hidden source position, m.
    pub source: Point3,
    /// Start of the UAV, m (its altitude is the flight altitude).
    pub start: Point3,
    /// Shadowing σ of the world and of the session's channel model, dB.
    pub sigma_db: f64,
    /// EIRP of the source, dBm.
    pub eirp_dbm: f64,
    pub session_seed: u64,
    pub world_seed: u64,
    pub max_legs: u32,
    pub leg_length_m: f64,
    pub sample_spacing_m: f64,
    pub altitude_m: f64,
    /// The planner: the session default, except that the paper's
    /// progressive method flies the paper's path toward its estimate.
    pub planning: PlanningModeDto,
}

impl FlightSpec {
    /// Flight `trial` of an experiment seeded with `seed`: the source, the
    /// random start and both seeds of [`Trial::draw`] over the default ROI,
    /// so the flight over HTTP equals the in-process one bit for bit.
    pub fn trial(seed: u64, trial: u64, estimator: EstimatorDto, sigma_db: f64) -> Self {
        let roi = SessionConfig::default().roi;
        let half = roi.x_max_m;
        let draw = Trial::draw(seed, trial, &roi);
        Self {
            uav_id: format!("sim-{seed}-{trial}"),
            estimator,
            roi_half_width_m: half,
            source: draw.source,
            start: draw.random_start,
            sigma_db,
            eirp_dbm: WorldConfig::default().eirp_dbm,
            session_seed: draw.session_seed,
            world_seed: draw.world_seed,
            max_legs: 30,
            leg_length_m: 100.0,
            sample_spacing_m: 10.0,
            altitude_m: 100.0,
            planning: PlanningMode::for_simulated_flight(estimator.into()).into(),
        }
    }

    /// The create-session body of this flight.
    pub fn session_request(&self) -> SessionCreate {
        let mut req = SessionCreate::new(self.uav_id.clone(), self.start.x_m, self.start.y_m);
        let h = self.roi_half_width_m;
        req.roi = RegionSettings {
            x_min_m: -h,
            x_max_m: h,
            y_min_m: -h,
            y_max_m: h,
            z_min_m: 0.0,
            z_max_m: 0.0,
        };
        req.channel.shadowing_sigma_db = self.sigma_db;
        req.estimator = self.estimator;
        req.flight.leg_length_m = self.leg_length_m;
        req.flight.sample_spacing_m = self.sample_spacing_m;
        req.flight.altitude_m = self.altitude_m;
        req.flight.planning = self.planning;
        req.termination.max_legs = self.max_legs;
        req.seed = Some(self.session_seed);
        req
    }

    /// The simulated world (i.i.d. shadowing with σ).
    pub fn world(&self) -> World {
        let mut config = WorldConfig {
            source: self.source,
            eirp_dbm: self.eirp_dbm,
            ..WorldConfig::default()
        };
        config.channel.shadowing_sigma_db = self.sigma_db;
        World::new(config, self.world_seed)
    }
}

/// What a flight over HTTP produced.
#[derive(Debug, Clone)]
pub struct FlightResult {
    pub session: SessionView,
    pub outcomes: Vec<LegOutcomeView>,
    pub status: SessionStatusDto,
    /// Horizontal and vertical distance of the final estimate from the source, m.
    pub final_error_m: Option<f64>,
}

/// Retry policy of one leg post: transient failures are retried (the post is idempotent).
#[derive(Debug, Clone, Copy)]
pub struct RetryPolicy {
    pub attempts: u32,
    pub backoff: Duration,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        Self {
            attempts: 4,
            backoff: Duration::from_millis(250),
        }
    }
}

fn to_point(p: &Position) -> Point3 {
    Point3::new(p.x_m, p.y_m, p.z_m)
}

/// Fly `spec` against the server: create the session, then fly each leg from
/// where the previous one ended to the returned waypoint and post it, until
/// the session stops. `progress` sees every answer with the current error, m.
pub async fn fly(
    client: &ApiClient,
    spec: &FlightSpec,
    retry: RetryPolicy,
    mut progress: impl FnMut(&LegOutcomeView, f64),
) -> Result<FlightResult, ClientError> {
    let session = client.create_session(&spec.session_request()).await?;
    let spacing = session.config.flight.sample_spacing_m;
    let mut world = spec.world();
    let mut position = to_point(&session.start);
    let mut waypoint = session.next_waypoint;
    let mut status = session.status;
    let mut outcomes = Vec::new();
    let mut sequence = 1;
    while let (SessionStatusDto::Active, Some(next)) = (status, waypoint) {
        let to = to_point(&next);
        let samples = world.fly_leg(&position, &to, spacing);
        let body = LegCreate {
            sequence,
            samples: samples.iter().map(SampleDto::from).collect(),
        };
        let mut attempt = 0;
        let answer = loop {
            attempt += 1;
            match client.post_leg(&session.id, &body).await {
                Ok(answer) => break answer,
                Err(e) if e.is_transient() && attempt < retry.attempts => {
                    tracing::warn!(error = %e, leg.sequence = sequence, "leg post failed; retrying");
                    tokio::time::sleep(retry.backoff * attempt).await;
                }
                Err(e) => return Err(e),
            }
        };
        let outcome = answer.body;
        let error_m = to_point(&outcome.estimate.position).distance_m(&spec.source);
        progress(&outcome, error_m);
        position = to;
        waypoint = outcome.next_waypoint;
        status = outcome.status;
        outcomes.push(outcome);
        sequence += 1;
    }
    let final_error_m = outcomes
        .last()
        .map(|o| to_point(&o.estimate.position).distance_m(&spec.source));
    Ok(FlightResult {
        session,
        outcomes,
        status,
        final_error_m,
    })
}
