-- Tenants and API keys (issue 12). Every session belongs to the tenant whose
-- key created it; sessions stored before keys existed belong to `default`,
-- the tenant of a server running without keys.
ALTER TABLE sessions ADD COLUMN tenant TEXT NOT NULL DEFAULT 'default';

-- At most one active session per UAV within a tenant: another tenant's UAV of
-- the same name neither conflicts with it nor learns that it exists.
DROP INDEX sessions_one_active_per_uav;
CREATE UNIQUE INDEX sessions_one_active_per_tenant_uav ON sessions (tenant, uav_id) WHERE status = 'active';
CREATE INDEX sessions_by_tenant_created ON sessions (tenant, created_at_ms, pk);

-- API keys: only the SHA-256 of each key is stored (hex); a revoked key keeps
-- its row (`revoked_at_ms` set) so that `keys list` shows what it was.
CREATE TABLE api_keys (
    id TEXT PRIMARY KEY,
    tenant TEXT NOT NULL,
    role TEXT NOT NULL CHECK (role IN ('read', 'write', 'admin')),
    key_hash TEXT NOT NULL UNIQUE,
    created_at_ms BIGINT NOT NULL,
    revoked_at_ms BIGINT
);
