//! A JSON body read into a contract type, with the offending field named:
//! every parse of a request or an export document goes through here.

use serde::de::DeserializeOwned;

use super::problem::{Problem, ProblemCode};

/// Parse `bytes` as a `T`, mapping serde's error to a problem that names the
/// field as a JSON pointer.
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, Problem> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value: T = serde_path_to_error::deserialize(&mut de).map_err(json_problem)?;
    de.end().map_err(|e| {
        Problem::new(
            ProblemCode::MalformedJson,
            format!("trailing characters after the JSON value: {e}"),
        )
    })?;
    Ok(value)
}

/// Read a `T` out of an already parsed JSON value, naming the offending field
/// as a JSON pointer on failure (as [`parse_json`] does for bytes).
pub fn parse_value<T: DeserializeOwned>(value: &serde_json::Value) -> Result<T, Problem> {
    serde_path_to_error::deserialize(value).map_err(json_problem)
}

fn json_problem(error: serde_path_to_error::Error<serde_json::Error>) -> Problem {
    let mut pointer = json_pointer(error.path());
    let inner = error.into_inner();
    let message = inner.to_string();
    use serde_json::error::Category;
    match inner.classify() {
        _ if message.starts_with("number out of range") => Problem::new(
            ProblemCode::NonFiniteNumber,
            format!(
                "{}: {message} (numbers must be finite f64 values)",
                display_pointer(&pointer)
            ),
        )
        .with_field(pointer),
        Category::Data => {
            // serde reports a missing field at its parent object; name the field itself.
            if let Some(name) = backticked(&message, "missing field `") {
                pointer = format!("{pointer}/{}", escape_pointer_token(name));
            } else if let Some(name) = backticked(&message, "unknown field `")
                && !pointer.ends_with(&format!("/{}", escape_pointer_token(name)))
            {
                pointer = format!("{pointer}/{}", escape_pointer_token(name));
            }
            Problem::new(
                ProblemCode::InvalidBody,
                format!("{}: {message}", display_pointer(&pointer)),
            )
            .with_field(pointer)
        }
        Category::Syntax | Category::Eof | Category::Io => Problem::new(
            ProblemCode::MalformedJson,
            format!("the request body is not valid JSON: {message}"),
        ),
    }
}

fn display_pointer(pointer: &str) -> &str {
    if pointer.is_empty() { "body" } else { pointer }
}

/// The text between `prefix` and the next backtick of `message`.
fn backticked<'a>(message: &'a str, prefix: &str) -> Option<&'a str> {
    let rest = message.strip_prefix(prefix)?;
    rest.split('`').next()
}

fn escape_pointer_token(token: &str) -> String {
    token.replace('~', "~0").replace('/', "~1")
}

/// RFC 6901 JSON pointer of a serde path (`samples[3].rssi_dbm` → `/samples/3/rssi_dbm`).
pub fn json_pointer(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let mut out = String::new();
    for segment in path.iter() {
        match segment {
            Segment::Seq { index } => {
                out.push('/');
                out.push_str(&index.to_string());
            }
            Segment::Map { key } => {
                out.push('/');
                out.push_str(&escape_pointer_token(key));
            }
            Segment::Enum { variant } => {
                out.push('/');
                out.push_str(&escape_pointer_token(variant));
            }
            Segment::Unknown => {}
        }
    }
    out
}
