//! How a SQL store keeps a leg and a session head, and the in-memory store
//! an idle session's head and legs: a stored body, CBOR with numbered field
//! names, deflated (a SQL store a body per leg, the in-memory store one for
//! all the legs unless they are too many for one, [`encode_legs`]).
//!
//! CBOR (ciborium: binary floats, shortened only where no bit is lost) gives
//! back every f64 bit for bit, the RNG state included; field names are
//! written as their index in [`BODY_FIELDS`]; the CBOR is deflated
//! (miniz_oxide). About 580 bytes for an 11-sample leg, about 710 for a
//! head. Each encoding checks that what it wrote reads back equal.

use super::{LegAppend, StoreError};
use rssi_core::session::{Session, SessionHead, SessionLeg};

fn backend(e: impl std::fmt::Display) -> StoreError {
    StoreError::Backend(e.to_string())
}

/// Field names of a [`SessionLeg`] and of a [`SessionHead`] written as their
/// index in this list in a stored body ([`encode_body`]), instead of the
/// name: append only, never reorder (the bodies already stored name fields
/// by these numbers). A name missing here is written as text and reads back
/// as well.
const BODY_FIELDS: &[&str] = &[
    "samples",
    "outcome",
    "position",
    "x_m",
    "y_m",
    "z_m",
    "rssi_dbm",
    "timestamp_s",
    "leg_number",
    "leg",
    "estimate",
    "cost",
    "kappa_db",
    "pso_iterations",
    "pso_stop",
    "lm_evaluations",
    "lm_termination",
    "mirror_ambiguous",
    "ambiguity_resolved",
    "covariance",
    "dims",
    "values_m2",
    "leg_confidence",
    "estimator",
    "estimate_confidence",
    "error_ellipse",
    "reference_covariance",
    "on_roi_boundary",
    "batch",
    "next_waypoint",
    "next_leg_plan",
    "status",
    "stop_reason",
    "kind",
    "probability",
    "semi_major_m",
    "semi_minor_m",
    "orientation_deg",
    "power_dbm",
    "residual_sigma_db",
    "covariance_sigma_db",
    "exponent",
    "exponent_fallback",
    "outliers",
    "censored",
    "decorrelation_m",
    "nugget_fraction",
    "decorrelation_estimated",
    "effective_samples",
    "curvature_covariance",
    "overhead_excluded",
    "residual_spread_db",
    "robust_scale_db",
    "irls_iterations",
    "starts",
    "evaluations",
    "moved_m",
    "threshold_m",
    "window_legs",
    "radius95_m",
    "target_m",
    "max_legs",
    // those of a session head (layout 3)
    "config",
    "roi",
    "x_min_m",
    "x_max_m",
    "y_min_m",
    "y_max_m",
    "z_min_m",
    "z_max_m",
    "channel",
    "frequency_ghz",
    "a",
    "b",
    "shadowing_sigma_db",
    "pso",
    "particles",
    "inertia",
    "cognitive",
    "social",
    "max_iterations",
    "stall_iterations",
    "stall_rel_tol",
    "initial_velocity_fraction",
    "max_velocity_fraction",
    "lm",
    "ftol",
    "xtol",
    "gtol",
    "patience",
    "mirror_rel_tol",
    "mirror_min_separation_m",
    "confidence",
    "mode",
    "min_confidence",
    "fusion",
    "p0_m2",
    "weighting",
    "process_noise_m2",
    "min_leg_variance_m2",
    "max_leg_variance_m2",
    "global_start",
    "grid_search",
    "grid_points_per_axis",
    "multistarts",
    "coarse_grid_fraction",
    "coarse_multistarts",
    "loss",
    "robust_starts",
    "outlier_threshold_sigma",
    "estimate_exponent",
    "exponent_prior_std",
    "exponent_max_std",
    "exponent_scale_min",
    "exponent_scale_max",
    "estimate_decorrelation",
    "decorrelation_max_lag_m",
    "decorrelation_min_pairs",
    "decorrelation_min_correlation",
    "decorrelation_min_residual_db",
    "decorrelation_range_m",
    "estimate_nugget",
    "correlogram_bins",
    "correlogram_min_bin_pairs",
    "correlogram_window_samples",
    "colocated_within_m",
    "min_nugget_fraction",
    "sensor_floor_dbm",
    "inflate_covariance",
    "structured_covariance",
    "max_elevation_deg",
    "exponent_uncertainty",
    "likelihood_region_points_per_axis",
    "min_samples_after_elevation_gate",
    "baseline",
    "max_triples",
    "ratio_unity_tol",
    "planner",
    "leg_length_m",
    "sample_spacing_m",
    "altitude_m",
    "heading_candidates",
    "min_leg_length_m",
    "max_leg_length_m",
    "information_headings",
    "information_lengths",
    "opening_legs",
    "approach_distance_m",
    "termination",
    "min_legs",
    "converge_move_m",
    "converge_window_legs",
    "target_radius95_m",
    "converge_max_radius95_m",
    "limits",
    "max_abs_coordinate_m",
    "max_altitude_m",
    "min_rssi_dbm",
    "max_rssi_dbm",
    "min_leg_span_m",
    "max_samples_per_leg",
    "max_roi_diagonals_outside",
    "seed",
    "rng",
    "state",
    "start",
    "first_waypoint",
    "no_fly_zones",
    "leg_count",
    "last_estimate",
    "legs_fused",
    "vertices_m",
    "threshold",
    "scale",
    "correlogram_min_share_z",
    "structured_information",
    "correlation_pairs",
    "structure_estimate",
    "structure_likelihood_max_samples",
    "structure_min_likelihood_ratio",
    "information_nugget",
    "plain_fit_information",
    "structure_allowance",
    "structure_allowance_factor",
    "covariance_structure_min_likelihood_ratio",
    "likelihood_mass_points_per_axis",
    "pooled_likelihood_mass_region",
];
/// Deflate level of a stored body (miniz: 0 none … 10 smallest).
const BODY_DEFLATE_LEVEL: u8 = 6;
/// Largest inflated body read back (a leg holds at most a few thousand
/// samples, a head a few kilobytes: far less).
const MAX_BODY_BYTES: usize = 64 * 1024 * 1024;
/// Most CBOR one body of an idle in-memory session's legs holds
/// ([`encode_legs`]); a longer session's legs take more bodies, so that
/// every body reads back within [`MAX_BODY_BYTES`] (the default session's
/// 30 legs of 11 samples are 38 KiB of CBOR).
const LEGS_BODY_CBOR_BYTES: usize = MAX_BODY_BYTES / 4;

/// Every map key of `value` that names a field of [`BODY_FIELDS`], as its index.
fn number_fields(value: &mut ciborium::Value) {
    match value {
        ciborium::Value::Map(entries) => {
            for (key, v) in entries.iter_mut() {
                if let Some(i) = key
                    .as_text()
                    .and_then(|k| BODY_FIELDS.iter().position(|f| *f == k))
                {
                    *key = ciborium::Value::Integer(i.into());
                }
                number_fields(v);
            }
        }
        ciborium::Value::Array(items) => items.iter_mut().for_each(number_fields),
        ciborium::Value::Tag(_, inner) => number_fields(inner),
        _ => {}
    }
}

/// [`number_fields`] undone: every integer map key as its field name.
fn name_fields(value: &mut ciborium::Value) -> Result<(), StoreError> {
    match value {
        ciborium::Value::Map(entries) => {
            for (key, v) in entries.iter_mut() {
                if let Some(i) = key.as_integer() {
                    let name = usize::try_from(i)
                        .ok()
                        .and_then(|i| BODY_FIELDS.get(i))
                        .ok_or_else(|| backend("stored body names an unknown field number"))?;
                    *key = ciborium::Value::Text((*name).to_owned());
                }
                name_fields(v)?;
            }
        }
        ciborium::Value::Array(items) => {
            for item in items {
                name_fields(item)?;
            }
        }
        ciborium::Value::Tag(_, inner) => name_fields(inner)?,
        _ => {}
    }
    Ok(())
}

/// `value` (a leg or a session head) as a stored body: CBOR (ciborium:
/// binary floats, shortened only where no bit is lost; field names numbered,
/// see [`BODY_FIELDS`]), deflated (miniz_oxide); checked to read back equal.
pub(crate) fn encode_body<T>(value: &T, what: &str) -> Result<Vec<u8>, StoreError>
where
    T: serde::Serialize + serde::de::DeserializeOwned + PartialEq,
{
    deflated_checked(&cbor_of(value)?, what, |back: &T| back == value)
}

/// `value` as CBOR with its field names numbered: what a body deflates.
fn cbor_of<T: serde::Serialize + ?Sized>(value: &T) -> Result<Vec<u8>, StoreError> {
    let mut tree = ciborium::Value::serialized(value).map_err(backend)?;
    number_fields(&mut tree);
    let mut cbor = Vec::new();
    ciborium::into_writer(&tree, &mut cbor).map_err(backend)?;
    Ok(cbor)
}

/// `cbor` deflated, checked to read back as a `T` that `is_value` accepts.
fn deflated_checked<T: serde::de::DeserializeOwned>(
    cbor: &[u8],
    what: &str,
    is_value: impl FnOnce(&T) -> bool,
) -> Result<Vec<u8>, StoreError> {
    let mut bytes = miniz_oxide::deflate::compress_to_vec(cbor, BODY_DEFLATE_LEVEL);
    // The deflater's buffer is sized for half the input: an in-memory
    // store keeps the body, so it keeps only its bytes.
    bytes.shrink_to_fit();
    let back: T = decode_body(&bytes, what)?;
    if !is_value(&back) {
        return Err(StoreError::Backend(format!(
            "{what} does not read back equal from its body"
        )));
    }
    Ok(bytes)
}

/// [`encode_body`] undone.
pub(crate) fn decode_body<T: serde::de::DeserializeOwned>(
    bytes: &[u8],
    what: &str,
) -> Result<T, StoreError> {
    let unreadable = |e: String| StoreError::Backend(format!("stored {what} is unreadable: {e}"));
    let cbor = miniz_oxide::inflate::decompress_to_vec_with_limit(bytes, MAX_BODY_BYTES)
        .map_err(|e| unreadable(e.to_string()))?;
    let mut tree: ciborium::Value =
        ciborium::from_reader(cbor.as_slice()).map_err(|e| unreadable(e.to_string()))?;
    name_fields(&mut tree)?;
    tree.deserialized().map_err(|e| unreadable(e.to_string()))
}

pub(crate) fn encode_leg(leg: &SessionLeg) -> Result<Vec<u8>, StoreError> {
    encode_body(leg, "leg")
}

pub(crate) fn decode_leg(bytes: &[u8]) -> Result<SessionLeg, StoreError> {
    decode_body(bytes, "leg")
}

pub(crate) fn encode_head(head: &SessionHead) -> Result<Vec<u8>, StoreError> {
    encode_body(head, "session head")
}

/// Every leg of `session` as stored bodies: one, unless the legs take more
/// than [`LEGS_BODY_CBOR_BYTES`] of CBOR (far beyond the default limits),
/// then halves until each fits ([`encode_legs_within`]): how the in-memory
/// store keeps an idle session. One deflate stream over many legs
/// (a CBOR array) shares its window and code tables across them, so it is
/// about a third smaller than the legs' bodies apiece (20.3 against 31.1 KiB
/// for a 30-leg `batch_ml` flight of 630 samples), and it is one allocation.
pub(crate) fn encode_legs(session: &Session) -> Result<Vec<Vec<u8>>, StoreError> {
    let legs = (0..session.legs().len())
        .map(|k| leg_of(session, k))
        .collect::<Result<Vec<SessionLeg>, _>>()?;
    let mut bodies = Vec::with_capacity(1);
    encode_legs_within(&legs, LEGS_BODY_CBOR_BYTES, &mut bodies)?;
    Ok(bodies)
}

/// `legs` as bodies of at most `max_cbor_bytes` of CBOR each, in order:
/// one body when they fit, else each half on its own, until a body holds
/// one leg (which a SQL store would keep as one body too).
pub(crate) fn encode_legs_within(
    legs: &[SessionLeg],
    max_cbor_bytes: usize,
    bodies: &mut Vec<Vec<u8>>,
) -> Result<(), StoreError> {
    let cbor = cbor_of(legs)?;
    if cbor.len() > max_cbor_bytes && legs.len() > 1 {
        let (first, rest) = legs.split_at(legs.len() / 2);
        encode_legs_within(first, max_cbor_bytes, bodies)?;
        return encode_legs_within(rest, max_cbor_bytes, bodies);
    }
    bodies.push(deflated_checked(
        &cbor,
        "legs",
        |back: &Vec<SessionLeg>| back.as_slice() == legs,
    )?);
    Ok(())
}

/// [`encode_legs`] undone: the legs of every body, in order.
pub(crate) fn decode_legs(bodies: &[Vec<u8>]) -> Result<Vec<SessionLeg>, StoreError> {
    let mut legs = Vec::new();
    for body in bodies {
        legs.extend(decode_body::<Vec<SessionLeg>>(body, "legs")?);
    }
    Ok(legs)
}

/// Leg `index` (0-based) of `session`.
fn leg_of(session: &Session, index: usize) -> Result<SessionLeg, StoreError> {
    session
        .leg_part(index)
        .ok_or_else(|| backend(format!("the session has no leg {}", index + 1)))
}

/// Leg `index` (0-based) of `session`, encoded.
pub(crate) fn encoded_leg(session: &Session, index: usize) -> Result<Vec<u8>, StoreError> {
    encode_leg(&leg_of(session, index)?)
}

/// What an append writes: its leg's row body and the session's new head.
pub(crate) struct EncodedLeg {
    pub body: Vec<u8>,
    pub head: Vec<u8>,
}

impl EncodedLeg {
    /// The bodies of `append`, after checking that its leg is the
    /// session's last and numbered so (nothing of the earlier legs).
    pub fn of(append: &LegAppend) -> Result<Self, StoreError> {
        let sequence = append.leg.sequence;
        let legs = append.session.legs().len();
        if sequence == 0 || legs as u64 != sequence {
            return Err(StoreError::LegOutOfOrder {
                got: sequence,
                legs: legs.saturating_sub(1) as u64,
            });
        }
        Ok(Self {
            body: encoded_leg(&append.session, legs - 1)?,
            head: encode_head(&append.session.head())?,
        })
    }
}
