"""The parts of the training loop in :mod:`placecell.train`, one idea per module.

``data`` (the scan dataset, sampler and workers), ``optim`` (optimiser and schedule),
``checkpoint`` (save, load, refuse what does not fit), ``distributed`` (torchrun / DDP).
"""
