//! The JSON contract: every shape the API reads or writes, its OpenAPI
//! schema, its explicit mapping to and from core types, and the problem
//! documents of errors ([`problem`]). No HTTP here: the service layer and the
//! client speak these types, the HTTP layer only carries them.
//!
//! One file per resource: geometry, the closed name sets (enums), settings,
//! sessions, legs, export, locate, ops; [`json`] parses a body into them with
//! the offending field named.
//!
//! Core types stay free of `utoipa` and JSON concerns; every DTO here maps
//! field by field, starting from the core defaults, so a field added to the
//! core appears in the API only when it is added here.
//!
//! Frame: local east-north-up (x east, y north, z up), metres, unless a
//! session declares a WGS84 frame ([`FrameSettings`], translated by
//! [`crate::geodesy`]). Angles are
//! degrees counter-clockwise from east. Covariances are m².
#![allow(
    clippy::result_large_err,
    reason = "a Problem is the cold path: one ~180-byte move per rejected request, next to the JSON it becomes"
)]

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use rssi_core::batch::BatchEstimate;
use rssi_core::config::{
    BatchConfig, ChannelConfig, ConfidenceConfig, ConfidenceMode, CorrelationPairs, EstimatorKind,
    FusedCovariance, FusionConfig, FusionWeighting, GlobalStart, GridSearch, LegEstimatorConfig,
    LmConfig, PlannerConfig, PlanningMode, PsoConfig, ReferenceCovariance, RobustLoss,
    SessionConfig, StructureEstimate, TerminationConfig,
};
use rssi_core::geometry::{Covariance, ErrorEllipse, Point3, RegionOfInterest, Sample};
use rssi_core::leg::LegEstimate;
use rssi_core::planner::LegPlan;
use rssi_core::pso::PsoStop;
use rssi_core::session::{LegOutcome, SessionStatus, StopReason};

pub mod json;
pub mod problem;
pub mod spec;

mod enums;
mod events;
mod export;
mod geodetic;
mod geometry;
mod legs;
mod locate;
mod ops;
mod sessions;
mod settings;

pub use enums::*;
pub use events::*;
pub use export::*;
pub use geodetic::*;
pub use geometry::*;
pub use legs::*;
pub use locate::*;
pub use ops::*;
pub use sessions::*;
pub use settings::*;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_equal_the_core_defaults() {
        let req = SessionCreate::new("u", 0.0, 0.0);
        assert_eq!(req.to_config(), SessionConfig::default());
        let view = SessionConfigView::from(&SessionConfig::default());
        assert_eq!(view.solver, SolverSettings::default());
    }

    #[test]
    fn a_session_is_recreated_by_its_export_request() {
        use rssi_core::session::Session;
        let mut req = SessionCreate::new("u", 10.0, -20.0);
        req.estimator = EstimatorDto::Progressive;
        req.flight.leg_length_m = 80.0;
        req.solver.batch.loss = RobustLossDto::Cauchy { scale: 2.385 };
        req.solver.batch.decorrelation_m = Some(30.0);
        req.solver.fusion.reference_covariance = ReferenceCovarianceDto::LegGeometry;
        req.termination.target_radius95_m = Some(5.0);
        req.no_fly_zones = vec![NoFlyZone {
            vertices_m: vec![[100.0, 100.0], [200.0, 100.0], [150.0, 200.0]],
        }];
        let zones = req
            .no_fly_zones
            .iter()
            .map(|z| rssi_core::planner::Polygon {
                vertices_m: z.vertices_m.clone(),
            })
            .collect();
        let session =
            Session::with_no_fly_zones(req.to_config(), Point3::new(10.0, -20.0, 0.0), 77, zones)
                .unwrap();
        let again = SessionCreate::recreating("u", &session).unwrap();
        assert_eq!(again.to_config(), req.to_config());
        assert_eq!(again.seed, Some(77));
        assert_eq!(again.no_fly_zones, req.no_fly_zones);
        assert_eq!(
            (again.start.x_m, again.start.y_m),
            (Some(10.0), Some(-20.0))
        );
        // A setting the API cannot express makes the session unexportable, not wrong.
        let mut config = req.to_config();
        config.limits.max_samples_per_leg = 7;
        let odd = Session::new(config, Point3::new(0.0, 0.0, 0.0), 1).unwrap();
        assert!(SessionCreate::recreating("u", &odd).is_none());
    }

    #[test]
    fn config_fields_map_to_body_pointers() {
        assert_eq!(
            config_field_pointer("planner.leg_length_m"),
            "/flight/leg_length_m"
        );
        assert_eq!(config_field_pointer("start"), "/start");
        assert_eq!(
            config_field_pointer("pso.particles"),
            "/solver/pso/particles"
        );
        assert_eq!(
            config_field_pointer("fusion.reference_covariance.p0_m2"),
            "/solver/fusion/reference_covariance/p0_m2"
        );
        assert_eq!(config_field_pointer("roi.x_max_m"), "/roi/x_max_m");
    }
}
