//! Session exports: writing one from a stored session, and replaying one
//! through the core with verification. This is the one implementation behind
//! `GET /v1/sessions/{id}/export`, `POST /v1/sessions/import` and
//! `rssi-locator replay`.
//!
//! A replay re-creates the session from the export's `request` (the core is
//! deterministic given its seed) and ingests every leg's samples in order.
//! A verifying replay compares, per leg, the fingerprint of the samples and
//! the leg's whole answer (the [`LegOutcomeView`] as JSON) except
//! `session_id` and `received_at`, which name the source session and time;
//! after the last leg it compares `result`. Values are compared as JSON
//! values, numbers bit for bit, and the first difference is reported with
//! its JSON pointer into the document ([`Mismatch`]).

use serde_json::{Number, Value};

use super::checks::{leg_problem, session_from_request};
use super::records::{fingerprint, outcome_view};
use super::time::rfc3339_utc;
use crate::geodesy::translate::SessionFrame;
use crate::storage::SessionRecord;
use crate::wire::json::{parse_json, parse_value};
use crate::wire::problem::{Problem, ProblemCode};
use crate::wire::{
    ExportResult, ExportSource, ExportedLeg, LegOutcomeView, SESSION_EXPORT_FORMAT, SampleDto,
    SessionCreate, SessionExport,
};
use rssi_core::geometry::Sample;
use rssi_core::session::{LegError, Session};

/// The export document of a stored session.
pub fn export_session(record: &SessionRecord, now_ms: u64) -> Result<SessionExport, Problem> {
    let s = &record.session;
    let mut request = SessionCreate::recreating(&record.uav_id, s).ok_or_else(|| {
        Problem::internal(format!(
            "session {} holds settings the API cannot express; it cannot be exported",
            record.id
        ))
    })?;
    // The frame is re-declared with its origin explicit; the recorded
    // answers stay in ENU (what a replay compares), the geodetic copy being
    // a function of them and the frame.
    if let Some(frame) = SessionFrame::from_stored(record.frame.as_deref())? {
        frame.redeclare(&mut request);
    }
    let legs = s
        .legs()
        .iter()
        .zip(&record.legs)
        .enumerate()
        .map(|(k, (samples, leg))| {
            let mut outcome = outcome_view(record, k)
                .ok_or_else(|| Problem::internal("stored leg without an outcome"))?;
            outcome.geodetic = None;
            Ok(ExportedLeg {
                sequence: leg.sequence,
                received_at: rfc3339_utc(leg.received_at_ms),
                fingerprint: leg.fingerprint.clone(),
                samples: samples.iter().map(SampleDto::from).collect(),
                outcome,
            })
        })
        .collect::<Result<Vec<_>, Problem>>()?;
    if legs.len() != s.legs().len() {
        return Err(Problem::internal(
            "stored session without a record of every leg",
        ));
    }
    Ok(SessionExport {
        format: SESSION_EXPORT_FORMAT.to_owned(),
        source: ExportSource {
            session_id: record.id.to_string(),
            uav_id: record.uav_id.clone(),
            created_at: rfc3339_utc(record.created_at_ms),
            updated_at: rfc3339_utc(record.updated_at_ms),
            version: record.version,
            exported_at: rfc3339_utc(now_ms),
            generator: concat!("rssi-locator ", env!("CARGO_PKG_VERSION")).to_owned(),
        },
        request,
        legs,
        result: ExportResult::from(s),
    })
}

/// A parsed export: the typed document, and the JSON it was read from (the
/// recording a verifying replay compares against, member for member).
#[derive(Debug, Clone)]
pub struct ExportDocument {
    doc: SessionExport,
    raw: Value,
}

impl ExportDocument {
    /// Parse an export. A wrong or missing `format` is `unsupported_export_format`
    /// (checked first, so that another format is named as such); anything
    /// else off the schema is `invalid_body` with the pointer of the field.
    pub fn parse(bytes: &[u8]) -> Result<Self, Problem> {
        let mut raw: Value = parse_json(bytes)?;
        if let Some(request) = raw.get_mut("request") {
            crate::wire::fill_legacy_solver_settings(request);
        }
        match raw.get("format").and_then(Value::as_str) {
            Some(SESSION_EXPORT_FORMAT) => {}
            Some(other) => {
                return Err(Problem::new(
                    ProblemCode::UnsupportedExportFormat,
                    format!(
                        "format {other:?} is not supported; this server reads {SESSION_EXPORT_FORMAT:?}"
                    ),
                )
                .with_field("/format"));
            }
            None if !raw.is_object() => {
                return Err(Problem::new(
                    ProblemCode::InvalidBody,
                    "a session export is a JSON object",
                ));
            }
            None => {
                return Err(Problem::new(
                    ProblemCode::UnsupportedExportFormat,
                    format!(
                        "not a session export: format must be the string {SESSION_EXPORT_FORMAT:?}"
                    ),
                )
                .with_field("/format"));
            }
        }
        let doc = parse_value(&raw)?;
        Ok(Self { doc, raw })
    }

    pub fn export(&self) -> &SessionExport {
        &self.doc
    }

    pub fn leg_count(&self) -> usize {
        self.doc.legs.len()
    }
}

/// A difference between a replay and its recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Mismatch {
    /// The leg (1-based) that differs; `None` for the final `result`.
    pub sequence: Option<u64>,
    /// JSON pointer into the export of the first differing value.
    pub pointer: String,
    /// The recorded value there (`None`: the recording has nothing there).
    pub recorded: Option<Value>,
    /// The replayed value there (`None`: the replay has nothing there).
    pub replayed: Option<Value>,
}

impl Mismatch {
    /// The 422 `replay_mismatch` of this difference.
    pub fn problem(&self) -> Problem {
        let mut p = Problem::new(ProblemCode::ReplayMismatch, self.to_string())
            .with_field(self.pointer.clone());
        p.recorded = self.recorded.clone().map(Box::new);
        p.replayed = self.replayed.clone().map(Box::new);
        p
    }
}

impl std::fmt::Display for Mismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.sequence {
            Some(n) => write!(f, "leg {n} does not replay as recorded")?,
            None => write!(f, "the final result does not replay as recorded")?,
        }
        write!(
            f,
            ": at {} the recording has {} and the replay {}",
            self.pointer,
            show(self.recorded.as_ref()),
            show(self.replayed.as_ref())
        )
    }
}

fn show(value: Option<&Value>) -> String {
    const MAX: usize = 160;
    match value {
        None => "nothing".to_owned(),
        Some(v) => {
            let text = v.to_string();
            if text.len() <= MAX {
                text
            } else {
                let cut = (0..=MAX)
                    .rev()
                    .find(|&i| text.is_char_boundary(i))
                    .unwrap_or(0);
                format!("{}…", &text[..cut])
            }
        }
    }
}

/// One replayed leg.
#[derive(Debug, Clone, PartialEq)]
pub struct LegReplay {
    pub sequence: u64,
    /// The replayed answer (with the recording's `session_id` and `received_at`).
    pub outcome: LegOutcomeView,
    /// The first difference from the recording (always `None` without verification).
    pub mismatch: Option<Mismatch>,
}

/// A replay in progress: the re-created session, fed one recorded leg at a
/// time with [`Replay::step`] (so that a server can run each leg as one
/// bounded solve), then checked with [`Replay::check_result`].
#[derive(Debug, Clone)]
pub struct Replay {
    session: Session,
    /// The declared frame: its cautions (a polygon ROI) are part of each answer.
    frame: Option<SessionFrame>,
    verify: bool,
}

impl Replay {
    /// Re-create the session of `doc` (for `uav_id` instead of the request's,
    /// when given). Every check of `POST /v1/sessions` applies, with pointers
    /// under `/request`; the request must carry its seed.
    pub fn start(
        doc: &ExportDocument,
        verify: bool,
        uav_id: Option<&str>,
    ) -> Result<Self, Problem> {
        let mut request = doc.doc.request.clone();
        if let Some(uav_id) = uav_id {
            uav_id.clone_into(&mut request.uav_id);
        }
        let seed = request.seed.ok_or_else(|| {
            Problem::new(
                ProblemCode::InvalidBody,
                "the request of an export must carry the session's seed",
            )
            .with_field("/request/seed")
        })?;
        let (session, frame) =
            session_from_request(&request, seed).map_err(|p| under("/request", p))?;
        Ok(Self {
            session,
            frame,
            verify,
        })
    }

    /// Replay leg `index` (0-based; legs must be replayed in order).
    /// An invalid leg is a problem pointing into `/legs/{index}`; a
    /// difference from the recording is data ([`LegReplay::mismatch`]).
    pub fn step(&mut self, doc: &ExportDocument, index: usize) -> Result<LegReplay, Problem> {
        let at = format!("/legs/{index}");
        let leg = doc
            .doc
            .legs
            .get(index)
            .ok_or_else(|| Problem::internal(format!("replay of {at}, past the last leg")))?;
        let sequence = index as u64 + 1;
        if leg.sequence != sequence {
            return Err(Problem::new(
                ProblemCode::InvalidBody,
                format!(
                    "legs[{index}] must have sequence {sequence}, not {}",
                    leg.sequence
                ),
            )
            .with_field(format!("{at}/sequence")));
        }
        if self.session.legs().len() != index {
            return Err(Problem::internal("legs replayed out of order"));
        }
        let samples: Vec<Sample> =
            crate::wire::enu_samples(&leg.samples).map_err(|p| under(&at, p))?;
        let outcome = self
            .session
            .ingest_leg(&samples)
            .map_err(|e| leg_replay_problem(&at, &e))?;
        let mut view = LegOutcomeView::new(
            &leg.outcome.session_id,
            &outcome,
            samples.len(),
            leg.outcome.received_at.clone(),
        );
        if let Some(frame) = &self.frame {
            frame.annotate(&mut view.estimate);
        }
        let mut mismatch = None;
        if self.verify {
            let print = fingerprint(&samples);
            if print != leg.fingerprint {
                mismatch = Some(Mismatch {
                    sequence: Some(sequence),
                    pointer: format!("{at}/fingerprint"),
                    recorded: Some(Value::String(leg.fingerprint.clone())),
                    replayed: Some(Value::String(print)),
                });
            } else {
                let replayed = serde_json::to_value(&view).map_err(Problem::internal)?;
                mismatch = first_difference(
                    doc.raw.pointer(&format!("{at}/outcome")),
                    Some(&replayed),
                    format!("{at}/outcome"),
                )
                .map(|(pointer, recorded, replayed)| Mismatch {
                    sequence: Some(sequence),
                    pointer,
                    recorded,
                    replayed,
                });
            }
        }
        Ok(LegReplay {
            sequence,
            outcome: view,
            mismatch,
        })
    }

    /// After the last leg: the first difference of the session's state from
    /// the recorded `result` (always `None` without verification).
    pub fn check_result(&self, doc: &ExportDocument) -> Result<Option<Mismatch>, Problem> {
        if !self.verify {
            return Ok(None);
        }
        let replayed =
            serde_json::to_value(ExportResult::from(&self.session)).map_err(Problem::internal)?;
        Ok(
            first_difference(doc.raw.get("result"), Some(&replayed), "/result".to_owned()).map(
                |(pointer, recorded, replayed)| Mismatch {
                    sequence: None,
                    pointer,
                    recorded,
                    replayed,
                },
            ),
        )
    }

    pub fn session(&self) -> &Session {
        &self.session
    }

    pub fn into_session(self) -> Session {
        self.session
    }
}

/// A whole replay in one call (the CLI's): every leg, then the result.
/// Stops at the first invalid leg; differences are collected, not fatal.
pub fn replay_all(
    doc: &ExportDocument,
    verify: bool,
    mut on_leg: impl FnMut(&LegReplay),
) -> Result<(Replay, Vec<Mismatch>), Problem> {
    let mut replay = Replay::start(doc, verify, None)?;
    let mut mismatches = Vec::new();
    for index in 0..doc.leg_count() {
        let leg = replay.step(doc, index)?;
        on_leg(&leg);
        mismatches.extend(leg.mismatch);
    }
    mismatches.extend(replay.check_result(doc)?);
    Ok((replay, mismatches))
}

/// `problem` with its `field` moved under `prefix` (a JSON pointer).
fn under(prefix: &str, mut problem: Problem) -> Problem {
    problem.field = Some(format!(
        "{prefix}{}",
        problem.field.as_deref().unwrap_or_default()
    ));
    problem
}

fn leg_replay_problem(at: &str, e: &LegError) -> Problem {
    match e {
        LegError::SessionClosed { status } => Problem::new(
            ProblemCode::InvalidBody,
            format!(
                "{at}: the session was already {} before this leg; an export holds no legs after its session stopped",
                status.as_str()
            ),
        )
        .with_field(at),
        other => {
            let mut p = under(at, leg_problem(other));
            p.detail = format!("{at}: {}", p.detail);
            p
        }
    }
}

fn escape_token(token: &str) -> String {
    token.replace('~', "~0").replace('/', "~1")
}

fn same_number(a: &Number, b: &Number) -> bool {
    if a.is_f64() || b.is_f64() {
        a.as_f64().map(f64::to_bits) == b.as_f64().map(f64::to_bits)
    } else {
        a == b
    }
}

/// The first place (pointer, recorded, replayed) where two JSON values
/// differ: members in the replayed value's order, then members only the
/// recording has; numbers compared bit for bit. A member only the replay has
/// is no difference: it is a field added to the answers after the recording
/// was written (every value the recording holds is still checked).
fn first_difference(
    recorded: Option<&Value>,
    replayed: Option<&Value>,
    pointer: String,
) -> Option<(String, Option<Value>, Option<Value>)> {
    match (recorded, replayed) {
        (Some(Value::Object(a)), Some(Value::Object(b))) => {
            for (key, value) in b {
                let Some(recorded_value) = a.get(key) else {
                    continue;
                };
                let at = format!("{pointer}/{}", escape_token(key));
                if let Some(d) = first_difference(Some(recorded_value), Some(value), at) {
                    return Some(d);
                }
            }
            a.iter()
                .find(|(key, _)| !b.contains_key(*key))
                .map(|(key, value)| {
                    (
                        format!("{pointer}/{}", escape_token(key)),
                        Some(value.clone()),
                        None,
                    )
                })
        }
        (Some(Value::Array(a)), Some(Value::Array(b))) => (0..a.len().max(b.len()))
            .find_map(|i| first_difference(a.get(i), b.get(i), format!("{pointer}/{i}"))),
        (Some(Value::Number(a)), Some(Value::Number(b))) => {
            (!same_number(a, b)).then(|| (pointer, recorded.cloned(), replayed.cloned()))
        }
        (a, b) if a == b => None,
        (a, b) => Some((pointer, a.cloned(), b.cloned())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn differences_are_found_with_their_pointer() {
        let a = json!({"x": 1.0, "y": [1, 2, {"z": "a"}], "w": true});
        assert_eq!(first_difference(Some(&a), Some(&a), String::new()), None);
        let b = json!({"x": 1.0, "y": [1, 2, {"z": "b"}], "w": true});
        assert_eq!(
            first_difference(Some(&a), Some(&b), "/o".to_owned()),
            Some(("/o/y/2/z".to_owned(), Some(json!("a")), Some(json!("b"))))
        );
        let c =
            json!({"x": f64::from_bits(1.0f64.to_bits() + 1), "y": [1, 2, {"z": "a"}], "w": true});
        assert_eq!(
            first_difference(Some(&a), Some(&c), String::new()).map(|d| d.0),
            Some("/x".to_owned())
        );
        let d = json!({"x": 1.0, "y": [1, 2, {"z": "a"}], "w": true, "extra/1": 0});
        assert_eq!(
            first_difference(Some(&d), Some(&a), String::new()),
            Some(("/extra~11".to_owned(), Some(json!(0)), None))
        );
        // A field the recording predates is no difference.
        assert_eq!(first_difference(Some(&a), Some(&d), String::new()), None);
        let e = json!({"x": 1.0, "y": [1, 2], "w": true});
        assert_eq!(
            first_difference(Some(&a), Some(&e), String::new()).map(|d| (d.0, d.2)),
            Some(("/y/2".to_owned(), None))
        );
        assert!(first_difference(Some(&json!(-0.0)), Some(&json!(0.0)), String::new()).is_some());
    }
}
