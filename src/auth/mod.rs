//! Authentication and tenants (issue 12): API keys, roles, the principal of
//! a request, and the rule of when a server may run without keys.
//!
//! A key is `rsl_` followed by 64 hexadecimal digits: 256 bits from the OS
//! random-number generator (`getrandom`). Only its SHA-256 is stored (a key
//! of 256 random bits needs no slow password hash: nobody can enumerate
//! them). Each key belongs to one tenant and has one [`Role`]; every session
//! belongs to the tenant whose key created it, and no other tenant can see
//! it (the use cases answer 404, as for a session that does not exist).
//! Keys live in the session store ([`crate::storage::KeyStore`]) and are
//! managed by `rssi-locator keys create|list|revoke`; a server looks each
//! request's key up in the store, so a new or revoked key counts at once.

use std::net::SocketAddr;
use std::num::NonZeroU32;
use std::sync::Arc;
use std::time::Duration;

use sha2::{Digest as _, Sha256};

use crate::storage::{ApiKeyRecord, KeyStore, StoreError};

/// The tenant of a server running without keys (and of the sessions stored
/// before keys existed): a key of this tenant reaches them.
pub const DEFAULT_TENANT: &str = "default";
/// Prefix of every API key, so that a key is recognisable in a leaked file.
pub const KEY_PREFIX: &str = "rsl_";
/// Random bytes of a key (256 bits).
const KEY_BYTES: usize = 32;
/// Random bytes of a key's public identifier (what `keys list` and `keys revoke` name).
const KEY_ID_BYTES: usize = 8;

/// What a key's holder may do within its tenant; each role includes the ones before it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    /// `GET` of sessions, legs and exports.
    Read,
    /// Also create, post legs, import, locate and delete.
    Write,
    /// Also `GET /metrics` (counters of the whole service).
    Admin,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Read => "read",
            Self::Write => "write",
            Self::Admin => "admin",
        }
    }

    pub fn parse(text: &str) -> Option<Self> {
        match text {
            "read" => Some(Self::Read),
            "write" => Some(Self::Write),
            "admin" => Some(Self::Admin),
            _ => None,
        }
    }
}

/// Who sent a request: the tenant whose sessions it may reach, and its role.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Principal {
    pub tenant: String,
    pub role: Role,
    /// The key's identifier; `None` on a server running without keys.
    pub key_id: Option<String>,
}

impl Principal {
    /// The principal of every request to a server running without keys.
    pub fn open() -> Self {
        Self {
            tenant: DEFAULT_TENANT.to_owned(),
            role: Role::Admin,
            key_id: None,
        }
    }
}

/// `true` for a tenant name: the alphabet and length of a UAV id.
pub fn valid_tenant(tenant: &str) -> bool {
    crate::service::checks::valid_uav_id(tenant)
}

fn random_hex(bytes: usize) -> Result<String, String> {
    let mut buf = vec![0u8; bytes];
    getrandom::getrandom(&mut buf)
        .map_err(|e| format!("the OS random-number generator failed: {e}"))?;
    Ok(buf.iter().map(|b| format!("{b:02x}")).collect())
}

/// The stored form of a key: its SHA-256, hexadecimal.
pub fn hash_key(secret: &str) -> String {
    Sha256::digest(secret.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// A new key of `tenant` with `role`: the secret (shown once, never stored)
/// and the record to store.
pub fn generate_key(
    tenant: &str,
    role: Role,
    now_ms: u64,
) -> Result<(String, ApiKeyRecord), String> {
    if !valid_tenant(tenant) {
        return Err(format!(
            "invalid tenant {tenant:?}: 1-128 characters of A-Z a-z 0-9 . _ : -"
        ));
    }
    let secret = format!("{KEY_PREFIX}{}", random_hex(KEY_BYTES)?);
    let record = ApiKeyRecord {
        id: format!("key_{}", random_hex(KEY_ID_BYTES)?),
        tenant: tenant.to_owned(),
        role,
        key_hash: hash_key(&secret),
        created_at_ms: now_ms,
        revoked_at_ms: None,
    };
    Ok((secret, record))
}

/// Why a request was not authenticated (each a `401 unauthorized`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AuthFailure {
    /// No `Authorization` header on a server that requires keys.
    Missing,
    /// A header that is not `Bearer <key>`.
    Malformed,
    /// A key no record matches.
    Unknown,
    /// A key that was revoked.
    Revoked,
    /// The key store failed.
    Store(StoreError),
}

impl AuthFailure {
    pub fn describe(&self) -> &'static str {
        match self {
            Self::Missing => "this server requires an API key: send Authorization: Bearer <key>",
            Self::Malformed => "the Authorization header must be Bearer <key>",
            Self::Unknown => "the API key is not valid",
            Self::Revoked => "the API key was revoked",
            Self::Store(_) => "the key store failed",
        }
    }
}

/// Authenticates requests against the key store.
#[derive(Clone)]
pub struct Authenticator {
    keys: Arc<dyn KeyStore>,
    /// Whether a request without a key is refused (`false`: a server that
    /// started without keys, on loopback or with `--insecure-no-auth`).
    require_keys: bool,
}

impl Authenticator {
    pub fn new(keys: Arc<dyn KeyStore>, require_keys: bool) -> Self {
        Self { keys, require_keys }
    }

    pub fn requires_keys(&self) -> bool {
        self.require_keys
    }

    /// The principal of a request whose `Authorization` header is `header`.
    /// Without keys required, a request without a header is the open
    /// principal; one with a key is still checked (so keys work before the
    /// next restart makes them required).
    pub async fn authenticate(&self, header: Option<&[u8]>) -> Result<Principal, AuthFailure> {
        let Some(header) = header else {
            return if self.require_keys {
                Err(AuthFailure::Missing)
            } else {
                Ok(Principal::open())
            };
        };
        let text = std::str::from_utf8(header).map_err(|_| AuthFailure::Malformed)?;
        let (scheme, key) = text.trim().split_once(' ').ok_or(AuthFailure::Malformed)?;
        let key = key.trim();
        if !scheme.eq_ignore_ascii_case("bearer") || key.is_empty() {
            return Err(AuthFailure::Malformed);
        }
        let record = self
            .keys
            .find_key(&hash_key(key))
            .await
            .map_err(AuthFailure::Store)?
            .ok_or(AuthFailure::Unknown)?;
        if record.revoked_at_ms.is_some() {
            return Err(AuthFailure::Revoked);
        }
        Ok(Principal {
            tenant: record.tenant,
            role: record.role,
            key_id: Some(record.id),
        })
    }
}

/// How a server may start, given the keys in its store (`active_keys`),
/// its address and `--insecure-no-auth`: `Ok(true)` requires keys, `Ok(false)`
/// runs open (the caller logs a warning), `Err` refuses to start.
pub fn start_rule(
    active_keys: usize,
    listen: SocketAddr,
    insecure_no_auth: bool,
) -> Result<bool, String> {
    if active_keys > 0 {
        return Ok(true);
    }
    if listen.ip().is_loopback() || insecure_no_auth {
        return Ok(false);
    }
    Err(format!(
        "refusing to serve on {listen} without API keys: anyone who can reach it could read and \
         change every session. Create a key (`rssi-locator keys create --tenant NAME --role write`, \
         same --database-url), listen on a loopback address (127.0.0.1), or pass --insecure-no-auth"
    ))
}

/// Default requests per second of one tenant (sustained).
pub const DEFAULT_RATE_LIMIT_PER_S: u32 = 100;
/// Default burst of one tenant: requests beyond the sustained rate it may send at once.
pub const DEFAULT_RATE_LIMIT_BURST: u32 = 200;

type KeyedLimiter = governor::RateLimiter<
    String,
    governor::state::keyed::HashMapStateStore<String>,
    governor::clock::DefaultClock,
>;

/// Per-tenant request rate limits (GCRA, `governor`): a tenant beyond its
/// quota gets `429 rate_limited` with `Retry-After`, others are untouched.
#[derive(Clone)]
pub struct TenantLimiter {
    limiter: Option<Arc<KeyedLimiter>>,
}

impl TenantLimiter {
    /// `per_s` requests per second with bursts of `burst`; `per_s == 0`: no limit.
    pub fn new(per_s: u32, burst: u32) -> Self {
        let limiter = NonZeroU32::new(per_s).map(|rate| {
            let burst = NonZeroU32::new(burst).unwrap_or(rate);
            Arc::new(governor::RateLimiter::hashmap(
                governor::Quota::per_second(rate).allow_burst(burst),
            ))
        });
        Self { limiter }
    }

    /// `Err(wait)` when `tenant` is over its quota: how long until its next request may pass.
    pub fn check(&self, tenant: &str) -> Result<(), Duration> {
        use governor::clock::Clock as _;
        let Some(limiter) = &self.limiter else {
            return Ok(());
        };
        limiter.check_key(&tenant.to_owned()).map_err(|not_until| {
            not_until.wait_time_from(governor::clock::DefaultClock::default().now())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_random_prefixed_and_stored_as_sha256() {
        let (a, ra) = generate_key("acme", Role::Write, 1).unwrap();
        let (b, rb) = generate_key("acme", Role::Write, 1).unwrap();
        assert_ne!(a, b);
        assert_ne!(ra.id, rb.id);
        assert!(a.starts_with(KEY_PREFIX) && a.len() == KEY_PREFIX.len() + 2 * KEY_BYTES);
        assert_eq!(ra.key_hash, hash_key(&a));
        assert!(!ra.key_hash.contains(&a[KEY_PREFIX.len()..]));
        // The SHA-256 of "abc" (FIPS 180-2, appendix B.1).
        assert_eq!(
            hash_key("abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert!(generate_key("a b", Role::Read, 1).is_err());
    }

    #[test]
    fn the_start_rule() {
        let lo: SocketAddr = "127.0.0.1:8080".parse().unwrap();
        let any: SocketAddr = "0.0.0.0:8080".parse().unwrap();
        let v6: SocketAddr = "[::1]:8080".parse().unwrap();
        assert_eq!(start_rule(0, lo, false), Ok(false));
        assert_eq!(start_rule(0, v6, false), Ok(false));
        assert!(start_rule(0, any, false).is_err());
        assert_eq!(start_rule(0, any, true), Ok(false));
        assert_eq!(start_rule(1, any, false), Ok(true));
        assert_eq!(start_rule(1, lo, true), Ok(true));
    }

    #[test]
    fn a_tenant_over_its_quota_waits_and_others_do_not() {
        let limiter = TenantLimiter::new(1, 2);
        assert!(limiter.check("a").is_ok());
        assert!(limiter.check("a").is_ok());
        let wait = limiter.check("a").unwrap_err();
        assert!(wait > Duration::ZERO && wait <= Duration::from_secs(1));
        assert!(limiter.check("b").is_ok());
        assert!(TenantLimiter::new(0, 0).check("a").is_ok());
    }
}
