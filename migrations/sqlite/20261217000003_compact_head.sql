-- The session's head as a stored body (issue 14, layout 3): CBOR with
-- numbered field names, deflated, in `head`, like a leg's `legs.body`;
-- `state` is NULL in such a row. Rows of layouts 1 and 2 (the whole session,
-- or the head, as JSON in `state`) are converted by the server at connect.
ALTER TABLE sessions ADD COLUMN head BLOB;

-- SQLite alters no CHECK or NOT NULL constraint in place: `layout` (now also
-- 3) and `state` (now nullable) are replaced by new columns holding the same
-- values, under the same names.
ALTER TABLE sessions ADD COLUMN layout_3 INTEGER NOT NULL DEFAULT 1 CHECK (layout_3 IN (1, 2, 3));
UPDATE sessions SET layout_3 = layout;
ALTER TABLE sessions DROP COLUMN layout;
ALTER TABLE sessions RENAME COLUMN layout_3 TO layout;

ALTER TABLE sessions ADD COLUMN state_3 TEXT;
UPDATE sessions SET state_3 = state;
ALTER TABLE sessions DROP COLUMN state;
ALTER TABLE sessions RENAME COLUMN state_3 TO state;
