//! Authentication, roles and per-tenant rate limits of every request (see
//! [`crate::auth`]), and the [`Caller`] extractor that hands the principal
//! to the handlers.

use axum::extract::{FromRequestParts, Request, State};
use axum::http::{HeaderValue, Method, header, request::Parts};
use axum::middleware::Next;
use axum::response::{IntoResponse as _, Response};

use super::AppState;
use crate::auth::{AuthFailure, Principal, Role};
use crate::service::ServiceError;
use crate::wire::problem::{Problem, ProblemCode};

/// Paths served to anyone: probes and the API's description.
pub(crate) const PUBLIC_PATHS: [&str; 3] = ["/healthz", "/readyz", "/openapi.json"];
/// Prefix of the live pages and their assets, served to anyone: they hold
/// no data (the page asks the API for it, with the key typed into it).
pub(crate) const PUBLIC_PREFIX: &str = "/ui/";

/// Whether `path` (a request's path or a route template) needs no key.
pub(crate) fn is_public(path: &str) -> bool {
    PUBLIC_PATHS.contains(&path) || path.starts_with(PUBLIC_PREFIX)
}
/// The path that needs an `admin` key: counters of the whole service.
pub(crate) const ADMIN_PATHS: [&str; 1] = ["/metrics"];

/// The role a request needs: `admin` for the service's counters, `read`
/// for reading, `write` for anything that changes state or solves.
fn required_role(method: &Method, path: &str) -> Role {
    if ADMIN_PATHS.contains(&path) {
        Role::Admin
    } else if method == Method::GET || method == Method::HEAD {
        Role::Read
    } else {
        Role::Write
    }
}

/// The layer inside the access log: public paths pass; every other request
/// is authenticated (`401 unauthorized`), checked against its role (`403
/// forbidden`) and its tenant's rate limit (`429 rate_limited` with
/// `Retry-After`), then carries its [`Principal`] to the handler (and back
/// on the response, for the access log).
pub async fn authenticate(State(state): State<AppState>, mut req: Request, next: Next) -> Response {
    let path = req.uri().path().to_owned();
    if is_public(&path) || req.method() == Method::OPTIONS {
        return next.run(req).await;
    }
    let header = req
        .headers()
        .get(header::AUTHORIZATION)
        .map(HeaderValue::as_bytes);
    let principal = match state.authenticator().authenticate(header).await {
        Ok(principal) => principal,
        Err(AuthFailure::Store(e)) => return ServiceError::Store(e).into_response(),
        Err(failure) => {
            return Problem::new(ProblemCode::Unauthorized, failure.describe())
                .with_field("Authorization")
                .into_response();
        }
    };
    let needed = required_role(req.method(), &path);
    let mut response = if principal.role < needed {
        Problem::new(
            ProblemCode::Forbidden,
            format!(
                "a {} key cannot {} {path}: that needs a {} key",
                principal.role.as_str(),
                req.method(),
                needed.as_str()
            ),
        )
        .into_response()
    } else if let Err(wait) = rate_limited(&state, &principal) {
        let mut response = Problem::new(
            ProblemCode::RateLimited,
            format!(
                "tenant {} sent more requests than its limit (--rate-limit-per-s, --rate-limit-burst); retry after {} ms",
                principal.tenant,
                wait.as_millis()
            ),
        )
        .into_response();
        // Whole seconds, at least one: what `Retry-After` can say.
        let seconds = wait.as_secs() + u64::from(wait.subsec_nanos() > 0);
        if let Ok(v) = HeaderValue::from_str(&seconds.max(1).to_string()) {
            response.headers_mut().insert(header::RETRY_AFTER, v);
        }
        response
    } else {
        req.extensions_mut().insert(principal.clone());
        next.run(req).await
    };
    response.extensions_mut().insert(principal);
    response
}

/// A key's tenant over its rate limit: how long until its next request may
/// pass. A server without keys (one operator on loopback) is not limited.
fn rate_limited(state: &AppState, principal: &Principal) -> Result<(), std::time::Duration> {
    if principal.key_id.is_none() {
        return Ok(());
    }
    state.limiter().check(&principal.tenant)
}

/// The principal of the request, put there by [`authenticate`].
#[derive(Debug, Clone)]
pub struct Caller(pub Principal);

impl Caller {
    pub fn tenant(&self) -> &str {
        &self.0.tenant
    }
}

impl<S: Send + Sync> FromRequestParts<S> for Caller {
    type Rejection = Problem;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        // Only a router without the authentication layer lacks it: a bug,
        // never served as anyone's request.
        parts
            .extensions
            .get::<Principal>()
            .cloned()
            .map(Caller)
            .ok_or_else(|| Problem::internal("a request reached a handler unauthenticated"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roles_of_routes() {
        assert_eq!(required_role(&Method::GET, "/v1/sessions"), Role::Read);
        assert_eq!(required_role(&Method::POST, "/v1/sessions"), Role::Write);
        assert_eq!(
            required_role(&Method::DELETE, "/v1/sessions/x"),
            Role::Write
        );
        assert_eq!(required_role(&Method::POST, "/v1/locate"), Role::Write);
        assert_eq!(required_role(&Method::GET, "/metrics"), Role::Admin);
    }

    #[test]
    fn the_pages_and_probes_are_public_and_the_api_is_not() {
        for path in [
            "/healthz",
            "/readyz",
            "/openapi.json",
            "/ui/",
            "/ui/app.js",
            "/ui/sessions/{id}",
        ] {
            assert!(is_public(path), "{path}");
        }
        for path in [
            "/v1/sessions",
            "/metrics",
            "/ui",
            "/uix/",
            "/v1/sessions/x/events",
        ] {
            assert!(!is_public(path), "{path}");
        }
    }
}
