"""Jobs: the database's record of background work (source of truth for status)."""
