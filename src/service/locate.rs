//! One-shot locate: one estimate from one set of samples, no session.

use super::checks::{config_problem, leg_problem};
use super::{Service, ServiceError};
use crate::storage::random_u64;
use crate::wire::problem::{Problem, ProblemCode};
use crate::wire::{
    BatchView, CovarianceDto, ErrorEllipseDto, LegEstimateView, LocateMethod, LocateRequest,
    LocateResponse,
};
use rssi_core::baselines::{trilateration, weighted_centroid};
use rssi_core::batch::{BatchSolverConfig, GridCache};
use rssi_core::confidence::leg_confidence;
use rssi_core::config::SessionConfig;
use rssi_core::geometry::{Covariance, Sample};
use rssi_core::leg::{LegSolverConfig, estimate_leg};
use rssi_core::overhead::estimate_batch_gated;
use rssi_core::rng::SeededRng;
use rssi_core::session::ELLIPSE_PROBABILITY;
use rssi_core::validation::ValidLeg;

fn estimate_with_covariance(
    method: LocateMethod,
    estimate: rssi_core::geometry::Point3,
    covariance: Option<&Covariance>,
    sample_count: usize,
    seed: u64,
) -> LocateResponse {
    LocateResponse {
        method,
        estimate: estimate.into(),
        covariance: covariance.map(CovarianceDto::from),
        error_ellipse: covariance
            .map(|c| ErrorEllipseDto::from(&c.error_ellipse(ELLIPSE_PROBABILITY))),
        sample_count: sample_count as u64,
        seed,
        pso_lm: None,
        batch_ml: None,
    }
}

fn solve(
    method: LocateMethod,
    config: &SessionConfig,
    samples: &[Sample],
    seed: u64,
) -> Option<LocateResponse> {
    let mut rng = SeededRng::from_seed(seed);
    let n = samples.len();
    match method {
        LocateMethod::PsoLm => {
            let solver = LegSolverConfig::from_session(config);
            let leg = estimate_leg(samples, solver, None, &mut rng);
            let confidence = leg_confidence(
                samples,
                &leg.estimate,
                leg.kappa_db,
                config.channel.shadowing_sigma_db,
                &config.confidence,
            );
            let mut out =
                estimate_with_covariance(method, leg.estimate, leg.covariance.as_ref(), n, seed);
            out.pso_lm = Some(LegEstimateView::new(&leg, confidence));
            Some(out)
        }
        LocateMethod::BatchMl => {
            let solver = BatchSolverConfig::from_session(config);
            let batch =
                estimate_batch_gated(samples, solver, &[], &mut rng, &mut GridCache::default());
            let mut out = estimate_with_covariance(
                method,
                batch.estimate,
                batch.covariance.as_ref(),
                n,
                seed,
            );
            out.batch_ml = Some(BatchView::from(&batch));
            Some(out)
        }
        LocateMethod::Trilateration => trilateration(
            samples,
            &config.channel,
            &config.roi,
            &config.baseline,
            None,
        )
        .map(|p| estimate_with_covariance(method, p, None, n, seed)),
        LocateMethod::WeightedCentroid => weighted_centroid(samples, config.roi.z_min_m)
            .map(|p| estimate_with_covariance(method, p, None, n, seed)),
    }
}

/// One estimate from one set of samples with the chosen method (a
/// server-drawn seed when the request has none).
pub async fn locate(
    service: &Service,
    tenant: &str,
    body: LocateRequest,
) -> Result<LocateResponse, ServiceError> {
    let mut config = SessionConfig {
        roi: body.roi.to_core(),
        ..SessionConfig::default()
    };
    body.channel.apply(&mut config.channel);
    body.confidence.apply(&mut config.confidence);
    body.solver.apply(&mut config);
    config.validate().map_err(|e| config_problem(&e))?;
    service.limits().check_leg(body.samples.len())?;
    let samples: Vec<Sample> = crate::wire::enu_samples(&body.samples)?;
    let leg = ValidLeg::for_session(samples, &config).map_err(|e| leg_problem(&e))?;
    let seed = body.seed.unwrap_or_else(|| random_u64() & ((1 << 53) - 1));
    let method = body.method;
    let kind = match method {
        LocateMethod::PsoLm => "locate_pso_lm",
        LocateMethod::BatchMl => "locate_batch_ml",
        LocateMethod::Trilateration => "locate_trilateration",
        LocateMethod::WeightedCentroid => "locate_weighted_centroid",
    };
    let response = service
        .solver()
        .run(tenant, kind, move || {
            solve(method, &config, leg.samples(), seed)
        })
        .await?;
    response.ok_or_else(|| {
        Problem::new(
            ProblemCode::NoEstimate,
            format!(
                "{} found no estimate for these samples (e.g. no circle intersections inside the ROI)",
                method.as_str()
            ),
        )
        .with_field("/samples")
        .into()
    })
}
