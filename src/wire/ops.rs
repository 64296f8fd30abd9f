//! Health and readiness.

use super::*;

/// Liveness or readiness.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"status": "ok", "version": "0.1.0", "store": "memory"}))]
pub struct Health {
    /// `ok`, or `unavailable` (readiness only).
    pub status: String,
    /// Service version.
    pub version: String,
    /// Storage engine.
    pub store: String,
}
