//! The OpenAPI document made as strict as the server: every bound the one
//! validation ([`rssi_core::validation`], [`SampleLimits`], the page and
//! identifier rules) enforces is written into the schemas here, from the
//! same constants, so that a generated request a schema allows is one the
//! server reads (a fuzzer reaches the solvers) and a generated client
//! knows the rules. Rules across fields (the start inside the ROI, a leg's
//! span, `min ≤ max`) stay prose: JSON Schema cannot say them.
//!
//! Also: every one-element `oneOf` (utoipa's shape for a documented field
//! of a component type) becomes the plain reference, which common
//! generators read; and OpenAPI links chain create → leg → read → export
//! for stateful fuzzing and clients.

use rssi_core::config::SampleLimits;
use rssi_core::validation::{
    MAX_GRID_POINTS_PER_AXIS, MAX_IRLS_ITERATIONS, MAX_LM_PATIENCE, MAX_MULTISTARTS,
    MAX_NO_FLY_VERTICES, MAX_NO_FLY_ZONES, MAX_PLANNER_CANDIDATES, MAX_PLANNER_LENGTHS,
    MAX_PSO_ITERATIONS, MAX_PSO_PARTICLES, MAX_REGION_POINTS_PER_AXIS, MAX_ROBUST_STARTS,
    MAX_SESSION_LEGS, MIN_GRID_POINTS_PER_AXIS, MIN_LEG_SAMPLES_2D, MIN_NO_FLY_VERTICES,
    MIN_ROBUST_LOSS_PARAMETER, RIGHT_ANGLE_DEG,
};
use serde_json::{Value, json};

use super::SESSION_EXPORT_FORMAT;

/// Longest `uav_id`, characters.
pub const UAV_ID_MAX_CHARS: usize = 128;
/// The characters a `uav_id` may hold besides ASCII letters and digits.
pub const UAV_ID_PUNCTUATION: &[u8] = b"._:-";
/// Hexadecimal digits of a session id.
pub const SESSION_ID_HEX_DIGITS: usize = 32;
/// Largest integer every JSON client holds exactly (an IEEE double's
/// 53-bit mantissa): larger seeds are written as decimal strings.
pub const MAX_EXACT_JSON_INTEGER: u64 = (1 << 53) - 1;

/// `true` for 1 to [`UAV_ID_MAX_CHARS`] characters of `A-Z a-z 0-9` and
/// [`UAV_ID_PUNCTUATION`].
pub fn valid_uav_id(uav_id: &str) -> bool {
    (1..=UAV_ID_MAX_CHARS).contains(&uav_id.len())
        && uav_id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || UAV_ID_PUNCTUATION.contains(&b))
}

/// The regular expression of [`valid_uav_id`].
pub fn uav_id_pattern() -> String {
    // Escaped only where a character class needs it (`\u{5c}` `]` `^` `-`):
    // an escaped `:` is an error in ECMA-262's unicode mode.
    let punctuation: String = UAV_ID_PUNCTUATION
        .iter()
        .map(|&b| {
            if b"\\]^-".contains(&b) {
                format!("\\{}", b as char)
            } else {
                (b as char).to_string()
            }
        })
        .collect();
    format!("^[A-Za-z0-9{punctuation}]{{1,{UAV_ID_MAX_CHARS}}}$")
}

/// The regular expression of a session id.
pub fn session_id_pattern() -> String {
    format!("^[0-9a-f]{{{SESSION_ID_HEX_DIGITS}}}$")
}

/// A regular expression matching exactly the decimal numbers `0..=max`,
/// without sign or leading zeros.
pub fn decimal_at_most_pattern(max: u64) -> String {
    let digits: Vec<u8> = max.to_string().bytes().map(|b| b - b'0').collect();
    let n = digits.len();
    let mut alternatives = vec!["0".to_owned()];
    if n > 1 {
        alternatives.push(format!("[1-9][0-9]{{0,{}}}", n - 2));
    }
    // n digits: the prefix of `max`, a smaller digit, then any digits.
    for i in 0..n {
        let low = if i == 0 { 1 } else { 0 };
        if digits[i] > low {
            let prefix: String = digits[..i].iter().map(|d| d.to_string()).collect();
            let rest = n - i - 1;
            let tail = if rest > 0 {
                format!("[0-9]{{{rest}}}")
            } else {
                String::new()
            };
            alternatives.push(format!("{prefix}[{low}-{}]{tail}", digits[i] - 1));
        }
    }
    if n > 1 || digits[0] > 0 {
        alternatives.push(max.to_string());
    }
    format!("^({})$", alternatives.join("|"))
}

/// A seed read as a JSON integer `0..=2^64−1` or its decimal string, and
/// written as an integer up to [`MAX_EXACT_JSON_INTEGER`] and as a decimal
/// string above (which a JavaScript client would round).
pub mod seed {
    use serde::de::{self, Visitor};
    use serde::{Deserializer, Serializer};

    use super::MAX_EXACT_JSON_INTEGER;

    /// What a seed must be, in every refusal.
    pub const SEED_RULE: &str = "a seed is an integer 0 to 18446744073709551615, or that number as a decimal string (no sign, no leading zeros)";

    pub fn serialize<S: Serializer>(seed: &u64, s: S) -> Result<S::Ok, S::Error> {
        if *seed <= MAX_EXACT_JSON_INTEGER {
            s.serialize_u64(*seed)
        } else {
            s.collect_str(seed)
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
        d.deserialize_any(SeedVisitor)
    }

    /// `0` or digits without a leading zero, within `u64`.
    pub fn parse_decimal(text: &str) -> Option<u64> {
        let canonical = !text.is_empty()
            && text.bytes().all(|b| b.is_ascii_digit())
            && (text == "0" || !text.starts_with('0'));
        canonical.then(|| text.parse().ok()).flatten()
    }

    struct SeedVisitor;

    impl Visitor<'_> for SeedVisitor {
        type Value = u64;

        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(SEED_RULE)
        }

        fn visit_u64<E: de::Error>(self, v: u64) -> Result<u64, E> {
            Ok(v)
        }

        fn visit_i64<E: de::Error>(self, v: i64) -> Result<u64, E> {
            u64::try_from(v).map_err(|_| E::custom(SEED_RULE))
        }

        fn visit_f64<E: de::Error>(self, _: f64) -> Result<u64, E> {
            Err(E::custom(SEED_RULE))
        }

        fn visit_str<E: de::Error>(self, v: &str) -> Result<u64, E> {
            parse_decimal(v).ok_or_else(|| E::custom(SEED_RULE))
        }
    }

    /// The same for an optional seed (absent: drawn by the server).
    pub mod option {
        use serde::{Deserialize, Deserializer, Serializer};

        pub fn serialize<S: Serializer>(seed: &Option<u64>, s: S) -> Result<S::Ok, S::Error> {
            match seed {
                Some(seed) => super::serialize(seed, s),
                None => s.serialize_none(),
            }
        }

        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<u64>, D::Error> {
            #[derive(Deserialize)]
            struct Wrapped(#[serde(with = "super")] u64);
            Option::<Wrapped>::deserialize(d).map(|w| w.map(|Wrapped(v)| v))
        }
    }
}

/// One bound of a numeric setting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Bound {
    AtLeast(f64),
    Above(f64),
    AtMost(f64),
    Below(f64),
}

/// The bounds of every setting `SessionConfig::validate` checks one field
/// at a time, keyed by the core's dotted field (as its `ConfigError` names
/// it); [`super::config_field_pointer`] maps each onto the request.
pub fn setting_bounds() -> Vec<(&'static str, Vec<Bound>)> {
    use Bound::{Above, AtLeast, AtMost, Below};
    let limits = SampleLimits::default();
    let coordinate = vec![
        AtLeast(-limits.max_abs_coordinate_m),
        AtMost(limits.max_abs_coordinate_m),
    ];
    let count = |min: usize, max: usize| vec![AtLeast(min as f64), AtMost(max as f64)];
    vec![
        ("roi.x_min_m", coordinate.clone()),
        ("roi.x_max_m", coordinate.clone()),
        ("roi.y_min_m", coordinate.clone()),
        ("roi.y_max_m", coordinate.clone()),
        ("roi.z_min_m", coordinate.clone()),
        ("roi.z_max_m", coordinate),
        ("channel.frequency_ghz", vec![Above(0.0)]),
        ("channel.a", vec![Above(0.0)]),
        ("channel.shadowing_sigma_db", vec![Above(0.0)]),
        ("planner.leg_length_m", vec![Above(0.0)]),
        ("planner.sample_spacing_m", vec![Above(0.0)]),
        (
            "planner.altitude_m",
            vec![Above(0.0), AtMost(limits.max_altitude_m)],
        ),
        ("planner.max_leg_length_m", vec![Above(0.0)]),
        ("planner.min_leg_length_m", vec![Above(0.0)]),
        ("planner.approach_distance_m", vec![AtLeast(0.0)]),
        (
            "planner.heading_candidates",
            count(1, MAX_PLANNER_CANDIDATES),
        ),
        (
            "planner.information_headings",
            count(1, MAX_PLANNER_CANDIDATES),
        ),
        ("planner.information_lengths", count(1, MAX_PLANNER_LENGTHS)),
        ("pso.particles", count(1, MAX_PSO_PARTICLES)),
        (
            "pso.max_iterations",
            vec![AtMost(MAX_PSO_ITERATIONS as f64)],
        ),
        ("pso.inertia", vec![AtLeast(0.0)]),
        ("pso.cognitive", vec![AtLeast(0.0)]),
        ("pso.social", vec![AtLeast(0.0)]),
        ("lm.patience", count(1, MAX_LM_PATIENCE)),
        (
            "batch.loss.threshold",
            vec![AtLeast(MIN_ROBUST_LOSS_PARAMETER)],
        ),
        ("batch.loss.scale", vec![AtLeast(MIN_ROBUST_LOSS_PARAMETER)]),
        ("batch.exponent_uncertainty", vec![Above(0.0)]),
        (
            "batch.max_elevation_deg",
            vec![Above(0.0), AtMost(RIGHT_ANGLE_DEG)],
        ),
        (
            "batch.likelihood_region_points_per_axis",
            vec![AtLeast(2.0), AtMost(MAX_REGION_POINTS_PER_AXIS as f64)],
        ),
        (
            "batch.likelihood_mass_points_per_axis",
            vec![AtLeast(2.0), AtMost(MAX_REGION_POINTS_PER_AXIS as f64)],
        ),
        (
            "batch.irls_iterations",
            vec![AtMost(MAX_IRLS_ITERATIONS as f64)],
        ),
        ("batch.outlier_threshold_sigma", vec![Above(0.0)]),
        ("batch.robust_starts", count(1, MAX_ROBUST_STARTS)),
        ("batch.decorrelation_m", vec![Above(0.0)]),
        (
            "batch.grid_points_per_axis",
            count(MIN_GRID_POINTS_PER_AXIS, MAX_GRID_POINTS_PER_AXIS),
        ),
        ("batch.multistarts", count(1, MAX_MULTISTARTS)),
        ("batch.exponent_prior_std", vec![Above(0.0)]),
        ("batch.exponent_max_std", vec![Above(0.0)]),
        ("batch.exponent_scale_min", vec![Above(0.0), Below(1.0)]),
        ("batch.exponent_scale_max", vec![Above(1.0)]),
        ("confidence.min_confidence", vec![Above(0.0), AtMost(1.0)]),
        ("fusion.reference_covariance.p0_m2", vec![Above(0.0)]),
        ("fusion.min_leg_variance_m2", vec![Above(0.0)]),
        ("fusion.max_leg_variance_m2", vec![Above(0.0)]),
        ("fusion.process_noise_m2", vec![AtLeast(0.0)]),
        ("termination.max_legs", count(1, MAX_SESSION_LEGS)),
        ("termination.converge_window_legs", vec![AtLeast(1.0)]),
        ("termination.converge_move_m", vec![AtLeast(0.0)]),
        ("termination.converge_max_radius95_m", vec![Above(0.0)]),
        ("termination.target_radius95_m", vec![Above(0.0)]),
    ]
}

const SCHEMAS: &str = "/components/schemas";

/// The document `doc` with every rule of this module written in.
/// `max_page_limit` is the service's largest page of a listing.
pub fn tighten(doc: &mut Value, max_page_limit: usize) -> Result<(), String> {
    collapse_single_one_of(doc);
    let limits = SampleLimits::default();
    // Settings, through the create request (the same components serve
    // `POST /v1/locate`, the views and the export).
    for (field, bounds) in setting_bounds() {
        let pointer = super::config_field_pointer(field);
        let targets = property_targets(doc, &format!("{SCHEMAS}/SessionCreate"), &pointer);
        if targets.is_empty() {
            return Err(format!("{field}: no schema at {pointer} of SessionCreate"));
        }
        for target in targets {
            apply_bounds(doc, &target, &bounds)?;
        }
    }
    let coordinate = [
        Bound::AtLeast(-limits.max_abs_coordinate_m),
        Bound::AtMost(limits.max_abs_coordinate_m),
    ];
    for axis in ["x_m", "y_m"] {
        apply_bounds(
            doc,
            &format!("{SCHEMAS}/StartPosition/properties/{axis}"),
            &coordinate,
        )?;
    }
    // A sample's position has bounds an estimate's has not: its own schema.
    let mut sample_position = schema_at(doc, &format!("{SCHEMAS}/Position"))?.clone();
    if let Some(d) = sample_position.get_mut("description") {
        *d = json!(
            "Where a sample was taken, local east-north-up, metres: `z_m` is the altitude above ground."
        );
    }
    if let Some(map) = sample_position.as_object_mut() {
        map.remove("example");
    }
    set(doc, &format!("{SCHEMAS}/SamplePosition"), sample_position)?;
    for axis in ["x_m", "y_m"] {
        apply_bounds(
            doc,
            &format!("{SCHEMAS}/SamplePosition/properties/{axis}"),
            &coordinate,
        )?;
    }
    apply_bounds(
        doc,
        &format!("{SCHEMAS}/SamplePosition/properties/z_m"),
        &[Bound::Above(0.0), Bound::AtMost(limits.max_altitude_m)],
    )?;
    let sample_position_ref = json!({
        "$ref": "#/components/schemas/SamplePosition",
        "description": "Sensor position, m; `z_m` is the altitude above ground and must be > 0."
    });
    set(
        doc,
        &format!("{SCHEMAS}/SampleDto/properties/position"),
        sample_position_ref,
    )?;
    apply_bounds(
        doc,
        &format!("{SCHEMAS}/SampleDto/properties/rssi_dbm"),
        &[
            Bound::AtLeast(limits.min_rssi_dbm),
            Bound::AtMost(limits.max_rssi_dbm),
        ],
    )?;
    // Sample counts: the fewest a leg needs for a ground source (a 3-D
    // search needs one more, a rule across fields), the most a leg may hold.
    for schema in ["LegCreate", "LocateRequest"] {
        let samples = format!("{SCHEMAS}/{schema}/properties/samples");
        set_key(doc, &samples, "minItems", json!(MIN_LEG_SAMPLES_2D))?;
        set_key(doc, &samples, "maxItems", json!(limits.max_samples_per_leg))?;
    }
    for schema in ["LegCreate", "ExportedLeg"] {
        apply_bounds(
            doc,
            &format!("{SCHEMAS}/{schema}/properties/sequence"),
            &[Bound::AtLeast(1.0)],
        )?;
    }
    let zones = format!("{SCHEMAS}/SessionCreate/properties/no_fly_zones");
    set_key(doc, &zones, "maxItems", json!(MAX_NO_FLY_ZONES))?;
    let vertices = format!("{SCHEMAS}/NoFlyZone/properties/vertices_m");
    set_key(doc, &vertices, "minItems", json!(MIN_NO_FLY_VERTICES))?;
    set_key(doc, &vertices, "maxItems", json!(MAX_NO_FLY_VERTICES))?;
    // A vertex is `[east, north]`: exactly two numbers.
    let vertex = format!("{vertices}/items");
    set_key(doc, &vertex, "minItems", json!(2))?;
    set_key(doc, &vertex, "maxItems", json!(2))?;
    for schema in [
        "SessionCreate",
        "SessionView",
        "SessionSummary",
        "ExportSource",
    ] {
        uav_id_rule(doc, &format!("{SCHEMAS}/{schema}/properties/uav_id"))?;
    }
    set(
        doc,
        &format!("{SCHEMAS}/SessionExport/properties/format"),
        json!({
            "type": "string",
            "enum": [SESSION_EXPORT_FORMAT],
            "description": "Format and version of this document."
        }),
    )?;
    // Seeds.
    for schema in ["SessionCreate", "LocateRequest"] {
        set(
            doc,
            &format!("{SCHEMAS}/{schema}/properties/seed"),
            seed_request_schema(),
        )?;
    }
    for schema in ["SessionView", "LocateResponse"] {
        set(
            doc,
            &format!("{SCHEMAS}/{schema}/properties/seed"),
            seed_response_schema(),
        )?;
    }
    parameters(doc, max_page_limit)?;
    links(doc)?;
    // An event stream is a sequence of events (`event`, `id`, `data`: a
    // JSON text), which is what stream-aware checkers validate one by one.
    set(
        doc,
        "/paths/~1v1~1sessions~1{id}~1events/get/responses/200/content/text~1event-stream/schema",
        json!({
            "type": "object",
            "properties": {
                "event": {"type": "string"},
                "id": {"type": "string"},
                "data": {"type": "string"},
            },
        }),
    )?;
    unsigned_ranges(doc);
    Ok(())
}

/// utoipa writes a `u32` as `int32` with `minimum: 0` and a `u64` as
/// `int64` with `minimum: 0`, whose formats cap them at 2^31−1 and 2^63−1:
/// the server reads the whole unsigned range, so say that range instead
/// (a smaller bound written above stays).
fn unsigned_ranges(node: &mut Value) {
    match node {
        Value::Object(map) => {
            let unsigned = map.get("type").is_some_and(|t| t == "integer")
                && map
                    .get("minimum")
                    .is_some_and(|m| m.as_f64().is_some_and(|m| m >= 0.0));
            let max = match map.get("format").and_then(Value::as_str) {
                Some("int32") if unsigned => Some((json!(u32::MAX), "uint32")),
                Some("int64") if unsigned => Some((json!(u64::MAX), "uint64")),
                _ => None,
            };
            if let Some((max, format)) = max {
                map.insert("format".to_owned(), json!(format));
                map.entry("maximum").or_insert(max);
            }
            map.values_mut().for_each(unsigned_ranges);
        }
        Value::Array(items) => items.iter_mut().for_each(unsigned_ranges),
        _ => {}
    }
}

fn seed_request_schema() -> Value {
    json!({
        "description": "Seed of every random choice; drawn by the server (< 2^53) when omitted or null, and reported. An integer 0 to 2^64−1, or the same number as a decimal string (for clients whose numbers are doubles: above 2^53 − 1 = 9007199254740991 an integer would be rounded).",
        "oneOf": [
            {"type": "integer", "minimum": 0, "maximum": u64::MAX},
            {"type": "string", "pattern": decimal_at_most_pattern(u64::MAX)},
            {"type": "null"}
        ]
    })
}

fn seed_response_schema() -> Value {
    json!({
        "description": "Seed of the session's random choices (given or drawn by the server): an integer up to 2^53 − 1 = 9007199254740991 (every server-drawn seed), a decimal string above, so that every JSON client reads it exactly.",
        "oneOf": [
            {"type": "integer", "minimum": 0, "maximum": MAX_EXACT_JSON_INTEGER},
            {"type": "string", "pattern": decimal_at_most_pattern(u64::MAX)}
        ]
    })
}

fn uav_id_rule(doc: &mut Value, at: &str) -> Result<(), String> {
    set_key(doc, at, "pattern", json!(uav_id_pattern()))?;
    set_key(doc, at, "minLength", json!(1))?;
    set_key(doc, at, "maxLength", json!(UAV_ID_MAX_CHARS))
}

/// Path and query parameters: `id`, `sequence`, `uav_id`, `limit`.
fn parameters(doc: &mut Value, max_page_limit: usize) -> Result<(), String> {
    let Some(paths) = doc.get_mut("paths").and_then(Value::as_object_mut) else {
        return Err("no paths".to_owned());
    };
    for item in paths.values_mut() {
        let Some(item) = item.as_object_mut() else {
            continue;
        };
        for operation in item.values_mut() {
            let Some(params) = operation
                .get_mut("parameters")
                .and_then(Value::as_array_mut)
            else {
                continue;
            };
            for param in params {
                let name = param.get("name").and_then(Value::as_str).unwrap_or("");
                let name = name.to_owned();
                let Some(schema) = param.get_mut("schema").and_then(Value::as_object_mut) else {
                    continue;
                };
                match name.as_str() {
                    "id" => {
                        schema.insert("pattern".into(), json!(session_id_pattern()));
                    }
                    "sequence" => {
                        schema.insert("minimum".into(), json!(1));
                    }
                    "uav_id" => {
                        schema.insert("pattern".into(), json!(uav_id_pattern()));
                        schema.insert("minLength".into(), json!(1));
                        schema.insert("maxLength".into(), json!(UAV_ID_MAX_CHARS));
                    }
                    "limit" => {
                        schema.insert("minimum".into(), json!(1));
                        schema.insert("maximum".into(), json!(max_page_limit));
                    }
                    "Last-Event-ID" => {
                        // A header is present or absent, never `null`.
                        schema.clear();
                        schema.insert("type".into(), json!("string"));
                        schema.insert("pattern".into(), json!(decimal_at_most_pattern(u64::MAX)));
                    }
                    "offset" => {
                        schema.insert("minimum".into(), json!(0));
                        schema.insert("maximum".into(), json!(u32::MAX));
                    }
                    _ => {}
                }
            }
        }
    }
    Ok(())
}

/// OpenAPI links: from a created session to its reads, legs and export,
/// from a leg to its read, from an import to the imported session.
fn links(doc: &mut Value) -> Result<(), String> {
    let session_links = |id: &str| {
        json!({
            "GetSession": {"operationId": "session_get", "parameters": {"id": id},
                "description": "The session just created."},
            "PostLeg": {"operationId": "leg_create", "parameters": {"id": id},
                "description": "Post the session's next leg."},
            "ListLegs": {"operationId": "leg_list", "parameters": {"id": id},
                "description": "The session's legs."},
            "ExportSession": {"operationId": "session_export", "parameters": {"id": id},
                "description": "The session as one export document."},
            "DeleteSession": {"operationId": "session_delete", "parameters": {"id": id},
                "description": "Delete the session."}
        })
    };
    set_key(
        doc,
        "/paths/~1v1~1sessions/post/responses/201",
        "links",
        session_links("$response.body#/id"),
    )?;
    set_key(
        doc,
        "/paths/~1v1~1sessions~1import/post/responses/201",
        "links",
        session_links("$response.body#/id"),
    )?;
    set_key(
        doc,
        "/paths/~1v1~1sessions~1{id}~1legs/post/responses/201",
        "links",
        json!({
            "GetLeg": {"operationId": "leg_get",
                "parameters": {"id": "$response.body#/session_id", "sequence": "$response.body#/sequence"},
                "description": "The leg just stored."},
            "GetSession": {"operationId": "session_get",
                "parameters": {"id": "$response.body#/session_id"},
                "description": "The session after this leg."},
            "ExportSession": {"operationId": "session_export",
                "parameters": {"id": "$response.body#/session_id"},
                "description": "The session with this leg, as one export document."}
        }),
    )?;
    set_key(
        doc,
        "/paths/~1v1~1sessions~1{id}/get/responses/200",
        "links",
        json!({
            "PostLeg": {"operationId": "leg_create", "parameters": {"id": "$response.body#/id"},
                "description": "Post the session's next leg."},
            "ExportSession": {"operationId": "session_export", "parameters": {"id": "$response.body#/id"},
                "description": "The session as one export document."}
        }),
    )
}

/// Replace every `{"oneOf": [X], ...}` by `X` merged with its siblings
/// (`description`, `default`): the same schema, in the shape generators read.
fn collapse_single_one_of(node: &mut Value) {
    match node {
        Value::Object(map) => {
            if let Some(Value::Array(items)) = map.get("oneOf")
                && items.len() == 1
                && let Some(Value::Object(inner)) = map.remove("oneOf").and_then(|v| match v {
                    Value::Array(mut items) => items.pop(),
                    _ => None,
                })
            {
                for (key, value) in inner {
                    map.entry(key).or_insert(value);
                }
            }
            map.values_mut().for_each(collapse_single_one_of);
        }
        Value::Array(items) => items.iter_mut().for_each(collapse_single_one_of),
        _ => {}
    }
}

/// The pointers (into `doc`) of the schemas that `pointer` (`/a/b`, a path
/// of property names) reaches from the schema at `at`, through references
/// and `oneOf`/`anyOf`/`allOf` alternatives.
fn property_targets(doc: &Value, at: &str, pointer: &str) -> Vec<String> {
    let Some(node) = doc.pointer(at) else {
        return Vec::new();
    };
    if let Some(reference) = node.get("$ref").and_then(Value::as_str) {
        let target = reference.trim_start_matches('#').to_owned();
        return property_targets(doc, &target, pointer);
    }
    let Some(rest) = pointer.strip_prefix('/') else {
        return vec![at.to_owned()];
    };
    let (head, tail) = rest.split_once('/').map_or((rest, ""), |(h, t)| (h, t));
    let tail = if tail.is_empty() {
        String::new()
    } else {
        format!("/{tail}")
    };
    let mut found = Vec::new();
    for combinator in ["oneOf", "anyOf", "allOf"] {
        if let Some(alternatives) = node.get(combinator).and_then(Value::as_array) {
            for i in 0..alternatives.len() {
                found.extend(property_targets(
                    doc,
                    &format!("{at}/{combinator}/{i}"),
                    pointer,
                ));
            }
        }
    }
    if node.pointer(&format!("/properties/{head}")).is_some() {
        found.extend(property_targets(
            doc,
            &format!("{at}/properties/{head}"),
            &tail,
        ));
    }
    found
}

fn schema_at<'a>(doc: &'a Value, at: &str) -> Result<&'a Value, String> {
    doc.pointer(at).ok_or_else(|| format!("no schema at {at}"))
}

fn set(doc: &mut Value, at: &str, value: Value) -> Result<(), String> {
    let (parent, key) = at
        .rsplit_once('/')
        .ok_or_else(|| format!("bad pointer {at}"))?;
    let parent = doc
        .pointer_mut(parent)
        .and_then(Value::as_object_mut)
        .ok_or_else(|| format!("no object at {parent}"))?;
    parent.insert(key.replace("~1", "/").replace("~0", "~"), value);
    Ok(())
}

fn set_key(doc: &mut Value, at: &str, key: &str, value: Value) -> Result<(), String> {
    let node = doc
        .pointer_mut(at)
        .and_then(Value::as_object_mut)
        .ok_or_else(|| format!("no object at {at}"))?;
    node.insert(key.to_owned(), value);
    Ok(())
}

/// Write `bounds` into the numeric schema at `at` (integers as integers).
fn apply_bounds(doc: &mut Value, at: &str, bounds: &[Bound]) -> Result<(), String> {
    let node = doc
        .pointer_mut(at)
        .and_then(Value::as_object_mut)
        .ok_or_else(|| format!("no schema at {at}"))?;
    let is_integer = match node.get("type") {
        Some(Value::String(t)) => t == "integer",
        Some(Value::Array(types)) => types.iter().any(|t| t == "integer"),
        _ => false,
    };
    if !is_integer && !node.contains_key("type") {
        return Err(format!("{at} is not a plain numeric schema"));
    }
    let number = |v: f64| {
        if is_integer && v.fract() == 0.0 {
            json!(v as i64)
        } else {
            json!(v)
        }
    };
    for bound in bounds {
        let (key, value) = match *bound {
            Bound::AtLeast(v) => ("minimum", v),
            Bound::Above(v) => ("exclusiveMinimum", v),
            Bound::AtMost(v) => ("maximum", v),
            Bound::Below(v) => ("exclusiveMaximum", v),
        };
        // One lower and one upper bound: an exclusive one replaces the plain one.
        match key {
            "exclusiveMinimum" => {
                node.remove("minimum");
            }
            "exclusiveMaximum" => {
                node.remove("maximum");
            }
            _ => {}
        }
        node.insert(key.to_owned(), number(value));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_uav_id_pattern_says_the_rule() {
        assert_eq!(uav_id_pattern(), "^[A-Za-z0-9._:\\-]{1,128}$");
        assert!(valid_uav_id("fleet:a.b_c-1"));
        assert!(!valid_uav_id(""));
        assert!(!valid_uav_id(&"x".repeat(UAV_ID_MAX_CHARS + 1)));
    }

    #[test]
    fn the_decimal_pattern_is_exact_at_the_bound() {
        assert_eq!(decimal_at_most_pattern(0), "^(0)$");
        assert_eq!(decimal_at_most_pattern(7), "^(0|[1-6]|7)$");
        assert_eq!(
            decimal_at_most_pattern(250),
            "^(0|[1-9][0-9]{0,1}|[1-1][0-9]{2}|2[0-4][0-9]{1}|250)$"
        );
    }

    #[test]
    fn seeds_parse_as_decimals_without_sign_or_leading_zeros() {
        assert_eq!(seed::parse_decimal("0"), Some(0));
        assert_eq!(seed::parse_decimal("18446744073709551615"), Some(u64::MAX));
        for bad in ["", "+1", "-1", "01", "1.0", "18446744073709551616", " 1"] {
            assert_eq!(seed::parse_decimal(bad), None, "{bad:?}");
        }
    }
}
