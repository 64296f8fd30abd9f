-- Storage that grows by the leg (issue 14). `sessions.state` of a row of
-- layout 2 holds the session's head only (config, RNG and fusion state,
-- status, leg count, last estimate: JSON), rewritten by every leg; each leg's
-- samples and answer are in its own row's `body` (CBOR), written once. Rows
-- stored before (layout 1: the whole session as JSON in `state`) are
-- converted by the server at connect, which fills `body` from `state`.
ALTER TABLE sessions ADD COLUMN layout BIGINT NOT NULL DEFAULT 1 CHECK (layout IN (1, 2));
ALTER TABLE legs ADD COLUMN body BYTEA;
-- The answer's JSON copy: also in `state` until the conversion, in `body` after.
ALTER TABLE legs DROP COLUMN outcome;
