//! Extractors whose rejections are [`Problem`]s, never axum's plain text.

use axum::body::Bytes;
use axum::extract::path::ErrorKind;
use axum::extract::rejection::BytesRejection;
use axum::extract::rejection::PathRejection;
use axum::extract::{FromRequest, FromRequestParts, Path, Query, RawPathParams, Request};
use axum::http::{StatusCode, header, request::Parts};
use serde::de::DeserializeOwned;

use crate::wire::json::parse_json;
use crate::wire::problem::{Problem, ProblemCode};

/// A JSON body parsed with the offending field named on failure.
///
/// Needs `Content-Type: application/json` (a `charset` parameter, if any,
/// must be UTF-8); honours the router's body limit (413 beyond it).
#[derive(Debug, Clone, Copy, Default)]
pub struct ApiJson<T>(pub T);

impl<S, T> FromRequest<S> for ApiJson<T>
where
    S: Send + Sync,
    T: DeserializeOwned,
{
    type Rejection = Problem;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        require_json(&req)?;
        let bytes = Bytes::from_request(req, state)
            .await
            .map_err(body_rejection)?;
        parse_json(&bytes).map(ApiJson)
    }
}

/// The body of a JSON request read up to `limit` bytes, for a route whose
/// limit is not the router's (`413 payload_too_large` beyond it; `415` when
/// the body is not declared as JSON).
pub async fn json_body_with_limit(
    req: Request,
    limit: usize,
    limit_flag: &str,
) -> Result<Vec<u8>, Problem> {
    use axum::body::HttpBody as _;
    require_json(&req)?;
    let too_large = || {
        Problem::new(
            ProblemCode::PayloadTooLarge,
            format!(
                "the request body exceeds this route's limit of {limit} bytes (see {limit_flag})"
            ),
        )
    };
    let declared_length = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    if declared_length.is_some_and(|n| n > limit as u64) {
        return Err(too_large());
    }
    let mut body = req.into_body();
    let mut bytes = Vec::new();
    loop {
        let frame = std::future::poll_fn(|cx| std::pin::Pin::new(&mut body).poll_frame(cx)).await;
        match frame {
            None => return Ok(bytes),
            Some(Err(e)) => {
                return Err(Problem::new(
                    ProblemCode::MalformedJson,
                    format!("the request body could not be read: {e}"),
                ));
            }
            Some(Ok(frame)) => {
                if let Ok(data) = frame.into_data() {
                    if bytes.len() + data.len() > limit {
                        return Err(too_large());
                    }
                    bytes.extend_from_slice(&data);
                }
            }
        }
    }
}

/// Longest piece of a client's input echoed in a problem's detail, chars.
const MAX_ECHOED_CHARS: usize = 64;

/// `text` cut to [`MAX_ECHOED_CHARS`], marked when cut.
fn echo(text: &str) -> String {
    match text.char_indices().nth(MAX_ECHOED_CHARS) {
        Some((end, _)) => format!("{}…", &text[..end]),
        None => text.to_owned(),
    }
}

/// The `415 unsupported_media_type` of a body not declared as UTF-8 JSON,
/// naming the `Content-Type` header.
fn require_json(req: &Request) -> Result<(), Problem> {
    let declared = req.headers().get(header::CONTENT_TYPE);
    let refusal = match declared.map(|v| v.to_str()) {
        None => "send the body with the header `Content-Type: application/json`".to_owned(),
        Some(Err(_)) => {
            "the Content-Type header is not ASCII; send `Content-Type: application/json`".to_owned()
        }
        Some(Ok(value)) => match json_media_type_refusal(value) {
            None => return Ok(()),
            Some(why) => format!(
                "Content-Type `{}` is refused: {why}; send `Content-Type: application/json`",
                echo(value)
            ),
        },
    };
    Err(Problem::new(ProblemCode::UnsupportedMediaType, refusal).with_field("Content-Type"))
}

/// `None` when `value` declares a body this server parses: `application/json`
/// with, at most, a UTF-8 `charset` (RFC 8259: JSON between systems is
/// UTF-8); otherwise why not. Other `+json` types (`merge-patch+json`,
/// `problem+json`, …) have other meanings than a plain document, so they are
/// refused rather than read as one.
fn json_media_type_refusal(value: &str) -> Option<&'static str> {
    let mut parts = value.split(';');
    let essence = parts.next().unwrap_or_default().trim();
    if !essence.eq_ignore_ascii_case("application/json") {
        return Some("the body must be application/json");
    }
    for parameter in parts {
        let Some((name, charset)) = parameter.split_once('=') else {
            continue;
        };
        if name.trim().eq_ignore_ascii_case("charset") {
            let charset = charset.trim().trim_matches('"');
            if !(charset.eq_ignore_ascii_case("utf-8") || charset.eq_ignore_ascii_case("utf8")) {
                return Some("the body must be UTF-8");
            }
        }
    }
    None
}

fn body_rejection(rejection: BytesRejection) -> Problem {
    if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
        Problem::new(
            ProblemCode::PayloadTooLarge,
            "the request body exceeds the server's limit (see --max-body-bytes)",
        )
    } else {
        Problem::new(
            ProblemCode::MalformedJson,
            format!(
                "the request body could not be read: {}",
                rejection.body_text()
            ),
        )
    }
}

/// Path parameters; a parameter that does not parse is a 400 problem.
#[derive(Debug, Clone)]
pub struct ApiPath<T>(pub T);

impl<S, T> FromRequestParts<S> for ApiPath<T>
where
    S: Send + Sync,
    T: DeserializeOwned + Send,
{
    type Rejection = Problem;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        match Path::<T>::from_request_parts(parts, state).await {
            Ok(Path(v)) => Ok(ApiPath(v)),
            Err(rejection) => {
                let names: Vec<String> = RawPathParams::from_request_parts(parts, state)
                    .await
                    .map(|raw| raw.iter().map(|(name, _)| name.to_owned()).collect())
                    .unwrap_or_default();
                Err(path_problem(&rejection, &names))
            }
        }
    }
}

/// A path parameter that does not parse, in our words, with the parameter's
/// name as `field` (`names`: the route's parameters in order).
fn path_problem(rejection: &PathRejection, names: &[String]) -> Problem {
    let PathRejection::FailedToDeserializePathParams(failed) = rejection else {
        return Problem::new(ProblemCode::InvalidParameter, "the path has no parameters");
    };
    let (name, value, expected) = match failed.kind() {
        ErrorKind::ParseErrorAtKey {
            key,
            value,
            expected_type,
        } => (
            Some(key.clone()),
            Some(value.as_str()),
            Some(*expected_type),
        ),
        ErrorKind::ParseErrorAtIndex {
            index,
            value,
            expected_type,
        } => (
            names.get(*index).cloned(),
            Some(value.as_str()),
            Some(*expected_type),
        ),
        ErrorKind::ParseError {
            value,
            expected_type,
        } => (
            names.first().cloned(),
            Some(value.as_str()),
            Some(*expected_type),
        ),
        ErrorKind::InvalidUtf8InPathParam { key } => (Some(key.clone()), None, None),
        ErrorKind::DeserializeError { key, value, .. } => {
            (Some(key.clone()), Some(value.as_str()), None)
        }
        _ => (None, None, None),
    };
    let what = match expected {
        Some(t) if t.starts_with('u') || t.starts_with('i') => "must be a whole number",
        _ => "is invalid",
    };
    let detail = match (&name, value) {
        (Some(name), Some(value)) => {
            format!("path parameter `{name}` {what}, not `{}`", echo(value))
        }
        (Some(name), None) => format!("path parameter `{name}` is not valid UTF-8"),
        (None, _) => "a path parameter is invalid".to_owned(),
    };
    let problem = Problem::new(ProblemCode::InvalidParameter, detail);
    match name {
        Some(name) => problem.with_field(name),
        None => problem,
    }
}

/// The raw query as name/value pairs, parsed by each handler so that a bad
/// value is reported with its parameter's name.
#[derive(Debug, Clone, Default)]
pub struct ApiQuery(pub Vec<(String, String)>);

impl<S> FromRequestParts<S> for ApiQuery
where
    S: Send + Sync,
{
    type Rejection = Problem;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        Query::<Vec<(String, String)>>::from_request_parts(parts, state)
            .await
            .map(|Query(pairs)| ApiQuery(pairs))
            .map_err(|rejection| {
                Problem::new(
                    ProblemCode::InvalidParameter,
                    format!("invalid query string: {}", rejection.body_text()),
                )
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[expect(dead_code, reason = "only parsed")]
    struct Leg {
        samples: Vec<S>,
    }
    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[expect(dead_code, reason = "only parsed")]
    struct S {
        x_m: f64,
        rssi_dbm: f64,
    }

    fn problem(json: &str) -> Problem {
        parse_json::<Leg>(json.as_bytes()).expect_err("must fail")
    }

    #[test]
    fn errors_name_the_field() {
        let p = problem(r#"{"samples":[{"x_m":1,"rssi_dbm":2},{"x_m":"a","rssi_dbm":2}]}"#);
        assert_eq!(p.code, ProblemCode::InvalidBody);
        assert_eq!(p.field.as_deref(), Some("/samples/1/x_m"));

        let p = problem(r#"{"samples":[{"x_m":1}]}"#);
        assert_eq!(p.code, ProblemCode::InvalidBody);
        assert_eq!(p.field.as_deref(), Some("/samples/0/rssi_dbm"));

        let p = problem(r#"{"samples":[{"x_m":1,"rssi_dbm":1e999}]}"#);
        assert_eq!(p.code, ProblemCode::NonFiniteNumber);
        assert_eq!(p.field.as_deref(), Some("/samples/0/rssi_dbm"));

        let p = problem(r#"{"samples":[{"x_m":1,"rssi_dbm":2,"z":3}]}"#);
        assert_eq!(p.code, ProblemCode::InvalidBody);
        assert_eq!(p.field.as_deref(), Some("/samples/0/z"));

        assert_eq!(problem(r#"{"samples":["#).code, ProblemCode::MalformedJson);
        assert_eq!(problem("").code, ProblemCode::MalformedJson);
        assert_eq!(
            problem(r#"{"samples":[]} x"#).code,
            ProblemCode::MalformedJson
        );
    }
}
