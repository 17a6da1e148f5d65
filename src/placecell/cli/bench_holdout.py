"""`placecell bench holdout` (being written)."""
