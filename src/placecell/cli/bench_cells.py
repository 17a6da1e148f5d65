"""`placecell bench cells` (being written)."""
