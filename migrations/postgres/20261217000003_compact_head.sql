-- The session's head as a stored body (issue 14, layout 3): CBOR with
-- numbered field names, deflated, in `head`, like a leg's `legs.body`;
-- `state` is NULL in such a row. Rows of layouts 1 and 2 (the whole session,
-- or the head, as JSON in `state`) are converted by the server at connect.
ALTER TABLE sessions ADD COLUMN head BYTEA;
ALTER TABLE sessions ALTER COLUMN state DROP NOT NULL;
ALTER TABLE sessions DROP CONSTRAINT sessions_layout_check;
ALTER TABLE sessions ADD CONSTRAINT sessions_layout_check CHECK (layout IN (1, 2, 3));
