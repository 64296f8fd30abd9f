//! `/v1/sessions/{id}/events`: the session's event log as Server-Sent Events
//! (see [`crate::service::events`] for where the events come from).

use axum::extract::State;
use axum::http::HeaderMap;
use axum::response::sse::{Event, KeepAlive, Sse};
use futures_util::Stream;

use super::AppState;
use super::auth::Caller;
use super::extract::ApiPath;
use crate::service::events::{EventStream, StreamItem};
use crate::wire::problem::Problem;

/// The header an `EventSource` sends when it reconnects.
const LAST_EVENT_ID: &str = "last-event-id";

/// Follow a session live: Server-Sent Events.
///
/// The stream sends the session's events from the start, or after the one
/// named by `Last-Event-ID` (what a browser's `EventSource` sends when it
/// reconnects), then every new one as it is stored: `leg` (data: the leg's
/// answer, a `LegOutcomeView`, the same as its post answered), `status`
/// (`StatusEvent`: at creation, and when a leg converges or terminates the
/// session), `waypoint` (`WaypointEvent`: where to fly the next leg). Each
/// has an `id` that grows with the log. A finished session's stream ends
/// with an `end` event (`StreamEndEvent`, no id) once every event is sent,
/// as does a deleted one's; keep-alive comments are sent while idle.
///
/// Events come from the store: a leg committed by this server is streamed
/// at once, one committed by another replica of the same store within the
/// poll interval (`--events-poll-ms`, default 500 ms). At most
/// `--max-event-streams` (default 64) streams are open per server; one more
/// answers 503 `too_many_streams` with `Retry-After`.
#[utoipa::path(
    get,
    path = "/v1/sessions/{id}/events",
    tag = "sessions",
    params(
        ("id" = String, Path, description = "Session id (32 hex digits)."),
        ("Last-Event-ID" = Option<String>, Header, description = "Resume after this event id (a number a previous stream sent)."),
    ),
    responses(
        (status = 200, description = "`text/event-stream` of `leg`, `status`, `waypoint` and `end` events; the data of each is one JSON object (`LegOutcomeView`, `StatusEvent`, `WaypointEvent`, `StreamEndEvent`).", body = String, content_type = "text/event-stream"),
        (status = 400, description = "`Last-Event-ID` is not an event id (`invalid_parameter`).", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such session (`session_not_found`).", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "Every event stream slot is taken (`too_many_streams`) or the session store failed (`storage_unavailable`); retry after `Retry-After` seconds.", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn session_events(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
    headers: HeaderMap,
) -> Result<Sse<impl Stream<Item = Result<Event, axum::Error>>>, Problem> {
    let last_event_id = match headers.get(LAST_EVENT_ID) {
        None => None,
        Some(value) => Some(value.to_str().map_err(|_| {
            Problem::invalid_parameter("Last-Event-ID", "Last-Event-ID is not visible ASCII")
        })?),
    };
    let events = EventStream::open(state.service(), caller.tenant(), &id, last_event_id).await?;
    let keep_alive = state.service().events().config().keep_alive;
    let stream = futures_util::stream::unfold((state, events), |(state, mut events)| async move {
        let stop = || state.is_draining();
        let item = events.next(state.service(), &stop).await?;
        Some((sse_event(&item), (state, events)))
    });
    Ok(Sse::new(stream).keep_alive(KeepAlive::new().interval(keep_alive)))
}

/// One item as an SSE event (the `end` event has no id: a reconnect after
/// it resumes after the last real event).
fn sse_event(item: &StreamItem) -> Result<Event, axum::Error> {
    match item {
        StreamItem::Event(event) => Event::default()
            .id(event.id.to_string())
            .event(event.data.name())
            .json_data(&event.data),
        StreamItem::End(end) => Event::default().event("end").json_data(end),
    }
}
