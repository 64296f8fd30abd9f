-- Sessions and their legs (issue 6). `state` is the core `Session` as JSON
-- (config, RNG state, every leg's samples and outcome); `version` is bumped by
-- every committed write and compared-and-swapped by a leg append.
CREATE TABLE sessions (
    pk INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    uav_id TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('active', 'converged', 'terminated')),
    created_at_ms INTEGER NOT NULL,
    updated_at_ms INTEGER NOT NULL,
    version INTEGER NOT NULL,
    state TEXT NOT NULL
);

-- At most one active session per UAV, checked atomically with the insert.
CREATE UNIQUE INDEX sessions_one_active_per_uav ON sessions (uav_id) WHERE status = 'active';
CREATE INDEX sessions_by_created ON sessions (created_at_ms, pk);

-- One row per acknowledged leg; the primary key makes a duplicate leg impossible.
CREATE TABLE legs (
    session_id TEXT NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
    sequence INTEGER NOT NULL CHECK (sequence >= 1),
    fingerprint TEXT NOT NULL,
    received_at_ms INTEGER NOT NULL,
    -- The core `LegOutcome` as JSON (also inside `sessions.state`; kept per
    -- leg for exports and ad-hoc queries).
    outcome TEXT NOT NULL,
    PRIMARY KEY (session_id, sequence)
);
