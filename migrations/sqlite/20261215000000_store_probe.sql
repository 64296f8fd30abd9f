-- One row rewritten by the readiness probe after a write failed (issue 12):
-- a read succeeds on a full disk, only a write says the store works again.
CREATE TABLE store_probe (
    id INTEGER PRIMARY KEY,
    writes BIGINT NOT NULL
);
