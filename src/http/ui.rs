//! `/ui/`: the live pages for the people at the ground station, embedded in
//! the binary (plain HTML, JavaScript and CSS from `assets/ui/`; no CDN, no
//! build step, works offline). The pages read the API like any client: the
//! session list, then a session's event stream.

use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};

use super::extract::ApiPath;
use super::ops::typed_body;
use crate::service::records::parse_session_id;
use crate::wire::problem::Problem;

/// Each page is the shared head (style sheet, script) then its title and body.
const INDEX_HTML: &str = concat!(
    include_str!("../../assets/ui/head.html"),
    include_str!("../../assets/ui/index.html")
);
const SESSION_HTML: &str = concat!(
    include_str!("../../assets/ui/head.html"),
    include_str!("../../assets/ui/session.html")
);
const APP_JS: &str = include_str!("../../assets/ui/app.js");
const STYLE_CSS: &str = include_str!("../../assets/ui/style.css");

/// Everything a page loads comes from this server; nothing inline runs.
const CONTENT_SECURITY_POLICY: &str =
    "default-src 'none'; script-src 'self'; style-src 'self'; connect-src 'self'; img-src 'self'";

/// `body` as `content_type`, revalidated on every load (the binary may have changed).
fn asset(content_type: &'static str, body: &'static str) -> Response {
    let mut response = typed_body(content_type, body);
    let headers = response.headers_mut();
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    headers.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CONTENT_SECURITY_POLICY),
    );
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    response
}

/// The live page: the list of sessions.
///
/// Each session links to its live page; the list is re-read every 3 s.
#[utoipa::path(
    get,
    path = "/ui/",
    tag = "ui",
    responses((status = 200, description = "HTML page.", body = String, content_type = "text/html"))
)]
pub async fn ui_index() -> Response {
    asset("text/html; charset=utf-8", INDEX_HTML)
}

/// The live page of one session.
///
/// A plot of the flown track with the samples coloured by RSSI, the estimate
/// history, the current estimate with its 95 % ellipse, the next waypoint, a
/// scale bar and a north arrow, and the table of legs; it follows the
/// session's event stream, so it updates as legs are posted. The page is the
/// same for every well-formed id (an unknown session shows the API's 404 on
/// the page); a malformed id is a 404 `session_not_found`.
#[utoipa::path(
    get,
    path = "/ui/sessions/{id}",
    tag = "ui",
    params(("id" = String, Path, description = "Session id (32 hex digits).")),
    responses(
        (status = 200, description = "HTML page.", body = String, content_type = "text/html"),
        (status = 404, description = "Not a session id (`session_not_found`).", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn ui_session(ApiPath(id): ApiPath<String>) -> Response {
    // A malformed id is the API's 404 of that session (an unknown
    // well-formed one shows the API's 404 on the page).
    if let Err(problem) = parse_session_id(&id) {
        return problem.into_response();
    }
    asset("text/html; charset=utf-8", SESSION_HTML)
}

/// The script of the live pages.
#[utoipa::path(
    get,
    path = "/ui/app.js",
    tag = "ui",
    responses((status = 200, description = "JavaScript.", body = String, content_type = "text/javascript"))
)]
pub async fn ui_script() -> Response {
    asset("text/javascript; charset=utf-8", APP_JS)
}

/// The style sheet of the live pages.
#[utoipa::path(
    get,
    path = "/ui/style.css",
    tag = "ui",
    responses((status = 200, description = "CSS.", body = String, content_type = "text/css"))
)]
pub async fn ui_style() -> Response {
    asset("text/css; charset=utf-8", STYLE_CSS)
}
