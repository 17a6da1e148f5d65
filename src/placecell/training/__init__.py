"""The parts of the training loop in :mod:`placecell.training.loop`, one idea per module.

``objectives`` (what a batch costs: masked cross-entropy or triplet loss, and which batches it
wants), ``samplers`` (shuffled or place-grouped batches, resumable), ``views`` (a scan as its
encoder's input: points or a range image), ``data`` (the scan dataset and workers), ``optim``
(optimiser and schedule), ``checkpoint`` (save, load, refuse what does not fit),
``distributed`` (torchrun / DDP), ``logbook`` (log, TensorBoard, metrics files), ``setup`` (the
labelled training scans, batches and run folder), ``sampled_head`` (``train.head=sampled``: the
sharded Partial FC head, its row optimiser and per-rank checkpoint), ``snapshots``
(``train.snapshot_every`` and the ``train.max_minutes`` clock).
"""
