"""`placecell bench compare` (being written)."""
