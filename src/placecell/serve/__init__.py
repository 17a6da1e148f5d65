"""Deployment: the embedding model exported without its decoder (:mod:`.export`)."""
