//! A typed client of the API over plain HTTP (reqwest), used by
//! `rssi-locator fly`, `rssi-locator healthcheck` and the end-to-end tests.
#![allow(
    clippy::result_large_err,
    reason = "a Problem is the cold path: one ~180-byte move per rejected request, next to the JSON it becomes"
)]

use std::time::Duration;

use reqwest::StatusCode;
use serde::de::DeserializeOwned;
use thiserror::Error;

use crate::wire::problem::Problem;
use crate::wire::{
    Health, LegCreate, LegList, LegOutcomeView, LocateRequest, LocateResponse, SessionCreate,
    SessionView,
};

#[derive(Debug, Error)]
pub enum ClientError {
    /// The server answered with an error status (its problem when it sent one).
    #[error("HTTP {status}: {}", problem.as_ref().map_or_else(|| body.clone(), |p| format!("{} ({})", p.detail, p.code.as_str())))]
    Status {
        status: StatusCode,
        problem: Option<Problem>,
        body: String,
    },
    #[error("transport: {0}")]
    Transport(#[from] reqwest::Error),
    #[error("unexpected response body: {0}")]
    Decode(String),
}

impl ClientError {
    /// Worth retrying the same request: transport failures, timeouts, 503.
    pub fn is_transient(&self) -> bool {
        match self {
            Self::Transport(_) => true,
            Self::Status { status, .. } => *status == StatusCode::SERVICE_UNAVAILABLE,
            Self::Decode(_) => false,
        }
    }

    pub fn problem(&self) -> Option<&Problem> {
        match self {
            Self::Status { problem, .. } => problem.as_ref(),
            _ => None,
        }
    }
}

/// A response with its status, for calls where 200 and 201 differ.
#[derive(Debug, Clone)]
pub struct Answer<T> {
    pub status: StatusCode,
    pub body: T,
}

#[derive(Debug, Clone)]
pub struct ApiClient {
    http: reqwest::Client,
    base: String,
}

impl ApiClient {
    /// A client of the server at `base_url` (e.g. `http://127.0.0.1:8080`).
    pub fn new(base_url: &str, timeout: Duration) -> Result<Self, ClientError> {
        Self::with_key(base_url, timeout, None)
    }

    /// A client that sends `api_key` (when given) as `Authorization: Bearer
    /// <key>` with every request: what a server with API keys requires.
    pub fn with_key(
        base_url: &str,
        timeout: Duration,
        api_key: Option<&str>,
    ) -> Result<Self, ClientError> {
        let mut headers = reqwest::header::HeaderMap::new();
        if let Some(key) = api_key {
            let mut value = reqwest::header::HeaderValue::from_str(&format!("Bearer {key}"))
                .map_err(|_| {
                    ClientError::Decode(
                        "the API key is not a valid header value (rsl_ and 64 hex digits)".into(),
                    )
                })?;
            value.set_sensitive(true);
            headers.insert(reqwest::header::AUTHORIZATION, value);
        }
        let http = reqwest::Client::builder()
            .timeout(timeout)
            .default_headers(headers)
            .build()?;
        Ok(Self {
            http,
            base: base_url.trim_end_matches('/').to_owned(),
        })
    }

    pub fn base_url(&self) -> &str {
        &self.base
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    async fn decode<T: DeserializeOwned>(
        response: reqwest::Response,
    ) -> Result<Answer<T>, ClientError> {
        let status = response.status();
        let bytes = response.bytes().await?;
        if !status.is_success() {
            return Err(ClientError::Status {
                status,
                problem: serde_json::from_slice(&bytes).ok(),
                body: String::from_utf8_lossy(&bytes).into_owned(),
            });
        }
        serde_json::from_slice(&bytes)
            .map(|body| Answer { status, body })
            .map_err(|e| ClientError::Decode(e.to_string()))
    }

    pub async fn create_session(&self, body: &SessionCreate) -> Result<SessionView, ClientError> {
        let r = self
            .http
            .post(self.url("/v1/sessions"))
            .json(body)
            .send()
            .await?;
        Ok(Self::decode(r).await?.body)
    }

    pub async fn get_session(&self, id: &str) -> Result<SessionView, ClientError> {
        let r = self
            .http
            .get(self.url(&format!("/v1/sessions/{id}")))
            .send()
            .await?;
        Ok(Self::decode(r).await?.body)
    }

    pub async fn delete_session(&self, id: &str) -> Result<(), ClientError> {
        let r = self
            .http
            .delete(self.url(&format!("/v1/sessions/{id}")))
            .send()
            .await?;
        let status = r.status();
        if status.is_success() {
            return Ok(());
        }
        let bytes = r.bytes().await?;
        Err(ClientError::Status {
            status,
            problem: serde_json::from_slice(&bytes).ok(),
            body: String::from_utf8_lossy(&bytes).into_owned(),
        })
    }

    /// Post a leg; 201 for a new leg, 200 for a replayed one.
    pub async fn post_leg(
        &self,
        id: &str,
        body: &LegCreate,
    ) -> Result<Answer<LegOutcomeView>, ClientError> {
        let r = self
            .http
            .post(self.url(&format!("/v1/sessions/{id}/legs")))
            .json(body)
            .send()
            .await?;
        Self::decode(r).await
    }

    pub async fn list_legs(&self, id: &str) -> Result<LegList, ClientError> {
        let r = self
            .http
            .get(self.url(&format!("/v1/sessions/{id}/legs")))
            .send()
            .await?;
        Ok(Self::decode(r).await?.body)
    }

    pub async fn locate(&self, body: &LocateRequest) -> Result<LocateResponse, ClientError> {
        let r = self
            .http
            .post(self.url("/v1/locate"))
            .json(body)
            .send()
            .await?;
        Ok(Self::decode(r).await?.body)
    }

    pub async fn health(&self) -> Result<Health, ClientError> {
        let r = self.http.get(self.url("/healthz")).send().await?;
        Ok(Self::decode(r).await?.body)
    }
}
