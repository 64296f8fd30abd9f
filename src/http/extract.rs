//! Extractors whose rejections are [`Problem`]s, never axum's plain text.

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{FromRequest, FromRequestParts, Path, Query, Request};
use axum::http::{StatusCode, header, request::Parts};
use serde::de::DeserializeOwned;

use crate::wire::json::parse_json;
use crate::wire::problem::{Problem, ProblemCode};

/// A JSON body parsed with the offending field named on failure.
///
/// Needs `Content-Type: application/json` (or any `+json` type); honours the
/// router's body limit (413 beyond it).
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

/// The `415 unsupported_media_type` of a body not declared as JSON.
fn require_json(req: &Request) -> Result<(), Problem> {
    let declared_json = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(is_json_media_type);
    if declared_json {
        Ok(())
    } else {
        Err(Problem::new(
            ProblemCode::UnsupportedMediaType,
            "send the body with the header `Content-Type: application/json`",
        ))
    }
}

fn is_json_media_type(value: &str) -> bool {
    let essence = value
        .split(';')
        .next()
        .unwrap_or_default()
        .trim()
        .to_ascii_lowercase();
    essence == "application/json"
        || (essence.starts_with("application/") && essence.ends_with("+json"))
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
        Path::<T>::from_request_parts(parts, state)
            .await
            .map(|Path(v)| ApiPath(v))
            .map_err(|rejection| {
                Problem::new(
                    ProblemCode::InvalidParameter,
                    format!("invalid path parameter: {}", rejection.body_text()),
                )
            })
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
