//! The one error of the use cases.

use crate::storage::StoreError;
use crate::wire::problem::Problem;

/// Why a use case did not answer: a refusal the contract defines (its
/// problem document says which, what and where), a storage failure, or a bug.
/// The HTTP layer maps it onto the problem it answers with
/// (`From<ServiceError> for Problem`), adding the status and headers.
#[derive(Debug)]
pub enum ServiceError {
    /// The request is refused: a problem of the contract (4xx, or 503 for a
    /// solve that outlasted its limit).
    Rejected(Box<Problem>),
    /// The store failed or refused (a missing session is a 404, a UAV that
    /// already flies a session a 409, anything else a logged 500).
    Store(StoreError),
    /// A bug: logged, answered as a 500 without the cause.
    Internal(String),
}

impl ServiceError {
    pub fn internal(cause: impl std::fmt::Display) -> Self {
        Self::Internal(cause.to_string())
    }
}

impl From<Problem> for ServiceError {
    fn from(problem: Problem) -> Self {
        Self::Rejected(Box::new(problem))
    }
}

impl From<StoreError> for ServiceError {
    fn from(error: StoreError) -> Self {
        Self::Store(error)
    }
}

impl std::fmt::Display for ServiceError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Rejected(problem) => problem.fmt(f),
            Self::Store(e) => write!(f, "storage: {e}"),
            Self::Internal(cause) => write!(f, "internal error: {cause}"),
        }
    }
}

impl std::error::Error for ServiceError {}
