//! `rssi-locator replay <export.json>`: replay a session export offline
//! (no server) with the same replay and comparison as `POST /v1/sessions/import`,
//! print one row per leg, and exit 1 when any leg differs from the recording.

use std::io::Read as _;
use std::path::PathBuf;

use anyhow::Context as _;

use crate::service::replay::{ExportDocument, LegReplay, replay_all};
use crate::wire::problem::Problem;
use crate::wire::{EstimatorDto, LegOutcomeView};

#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// The export (`GET /v1/sessions/{id}/export`); `-` reads standard input.
    pub export: PathBuf,
    /// Replay without comparing the answers to the recorded ones.
    #[arg(long)]
    pub no_verify: bool,
}

fn problem_error(p: &Problem) -> anyhow::Error {
    match &p.field {
        Some(field) if !p.detail.contains(field.as_str()) => {
            anyhow::anyhow!("{} (at {field}; {})", p.detail, p.code.as_str())
        }
        _ => anyhow::anyhow!("{} ({})", p.detail, p.code.as_str()),
    }
}

fn read_export(path: &PathBuf) -> anyhow::Result<Vec<u8>> {
    if path.as_os_str() == "-" {
        let mut bytes = Vec::new();
        std::io::stdin()
            .read_to_end(&mut bytes)
            .context("cannot read the export from standard input")?;
        Ok(bytes)
    } else {
        std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))
    }
}

/// One table row: leg, session estimate, its 95 % ellipse's semi-major axis,
/// the session's and the leg's own confidence (the two `fly` prints too, named
/// alike, so the two tools can be compared line by line), next waypoint, verdict.
fn row(leg: &LegReplay, verify: bool) -> String {
    let o: &LegOutcomeView = &leg.outcome;
    let e = &o.estimate;
    let radius = e
        .error_ellipse
        .as_ref()
        .map_or_else(|| "-".to_owned(), |el| format!("{:.2}", el.semi_major_m));
    let next = o.next_waypoint.as_ref().map_or_else(
        || format!("{:>21}", o_status(o)),
        |w| format!("({:>8.2}, {:>8.2})", w.x_m, w.y_m),
    );
    let verdict = match (&leg.mismatch, verify) {
        (_, false) => "not verified".to_owned(),
        (None, true) => "match".to_owned(),
        (Some(m), true) => format!("MISMATCH at {}", m.pointer),
    };
    format!(
        "{:>4}  {:>12.2}  {:>12.2}  {:>16}  {:>13.3}  {:>9.3}  {next:>21}  {verdict}",
        leg.sequence,
        e.position.x_m,
        e.position.y_m,
        radius,
        e.confidence,
        o.leg_estimate.confidence
    )
}

fn o_status(o: &LegOutcomeView) -> &'static str {
    use crate::wire::SessionStatusDto;
    match o.status {
        SessionStatusDto::Active => "active",
        SessionStatusDto::Converged => "converged",
        SessionStatusDto::Terminated => "terminated",
    }
}

pub fn run(args: &ReplayArgs) -> anyhow::Result<()> {
    let bytes = read_export(&args.export)?;
    let doc = ExportDocument::parse(&bytes)
        .map_err(|p| problem_error(&p))
        .with_context(|| format!("{} is not a session export", args.export.display()))?;
    let verify = !args.no_verify;
    let export = doc.export();
    println!(
        "replay: session {} (UAV {}), estimator {}, seed {}, {} legs, {}",
        export.source.session_id,
        export.source.uav_id,
        EstimatorDto::as_str(export.request.estimator),
        export
            .request
            .seed
            .map_or_else(|| "-".to_owned(), |s| s.to_string()),
        doc.leg_count(),
        export.format
    );
    println!(
        "{:>4}  {:>12}  {:>12}  {:>16}  {:>13}  {:>9}  {:>21}  replay",
        "leg",
        "estimate x m",
        "estimate y m",
        "95% semi-major m",
        "session conf.",
        "leg conf.",
        "next waypoint m"
    );
    let (replay, mismatches) = replay_all(&doc, verify, |leg| println!("{}", row(leg, verify)))
        .map_err(|p| problem_error(&p))
        .context("the export cannot be replayed")?;
    let session = replay.session();
    let result_verdict = if !verify {
        "not verified"
    } else if mismatches.iter().any(|m| m.sequence.is_none()) {
        "MISMATCH"
    } else {
        "match"
    };
    println!(
        "result: {} after {} legs, {result_verdict}",
        session.status().as_str(),
        session.legs().len()
    );
    for m in &mismatches {
        println!("  {m}");
    }
    if mismatches.is_empty() {
        if verify {
            println!(
                "replay: every leg and the result as recorded ({} legs)",
                doc.leg_count()
            );
        }
        Ok(())
    } else {
        anyhow::bail!(
            "{} difference(s) from the recording; the first at {}",
            mismatches.len(),
            mismatches[0].pointer
        )
    }
}
