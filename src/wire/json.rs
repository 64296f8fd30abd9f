//! A JSON body read into a contract type, with the offending field named:
//! every parse of a request or an export document goes through here.

use serde::de::DeserializeOwned;

use super::problem::{Problem, ProblemCode};

/// Parse `bytes` as a `T`, mapping serde's error to a problem that names the
/// field as a JSON pointer.
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, Problem> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value: T =
        serde_path_to_error::deserialize(&mut de).map_err(|e| json_problem(e, Some(bytes)))?;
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
    serde_path_to_error::deserialize(value).map_err(|e| json_problem(e, None))
}

/// The problem of a parse error; `source` is the text parsed, when it was
/// text (to recognise a `NaN` or `Infinity`, which JSON does not have).
fn json_problem(
    error: serde_path_to_error::Error<serde_json::Error>,
    source: Option<&[u8]>,
) -> Problem {
    let mut pointer = json_pointer(error.path());
    let inner = error.into_inner();
    let message = inner.to_string();
    use serde_json::error::Category;
    match inner.classify() {
        Category::Syntax
            if source
                .is_some_and(|text| non_finite_literal_at(text, inner.line(), inner.column())) =>
        {
            let problem = Problem::new(
                ProblemCode::NonFiniteNumber,
                format!(
                    "{}: NaN and Infinity are not JSON numbers (numbers must be finite f64 values)",
                    display_pointer(&pointer)
                ),
            );
            if pointer.is_empty() {
                problem
            } else {
                problem.with_field(pointer)
            }
        }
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

/// Whether the token at `line`:`column` (1-based, as serde_json reports a
/// syntax error) of `text` is `NaN`, `Infinity` or `inf`, in any case and sign.
fn non_finite_literal_at(text: &[u8], line: usize, column: usize) -> bool {
    let line_start = if line <= 1 {
        0
    } else {
        match text
            .iter()
            .enumerate()
            .filter(|(_, b)| **b == b'\n')
            .nth(line - 2)
        {
            Some((at, _)) => at + 1,
            None => return false,
        }
    };
    let at = (line_start + column.saturating_sub(1)).min(text.len().saturating_sub(1));
    let in_token = |b: u8| b.is_ascii_alphabetic() || b == b'-' || b == b'+';
    let mut start = at;
    while start > line_start && text.get(start - 1).copied().is_some_and(in_token) {
        start -= 1;
    }
    let mut end = start;
    while text.get(end).copied().is_some_and(in_token) {
        end += 1;
    }
    let token = text[start..end]
        .strip_prefix(b"-")
        .or_else(|| text[start..end].strip_prefix(b"+"))
        .unwrap_or(&text[start..end]);
    [&b"nan"[..], b"infinity", b"inf"]
        .iter()
        .any(|literal| token.eq_ignore_ascii_case(literal))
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
