"""Training: the loop in :mod:`placecell.training.loop` and its parts, one idea per module.

``objectives`` (what a batch costs: masked cross-entropy or triplet loss, and which batches it
wants), ``samplers`` (shuffled or place-grouped batches, resumable), ``data`` (the scan dataset
and workers; a scan's model input is :mod:`placecell.models.views`), ``optim`` (optimiser and
schedule), ``checkpoint`` (what resuming needs, and refusing what does not fit; a trained model
is read back by :mod:`placecell.models.trained`), ``progress`` (steps, epochs, the best so far),
``distributed`` (torchrun / DDP), ``logbook`` (log, TensorBoard, metrics files), ``setup`` (the
labelled training scans, batches and run folder), ``sampled_head`` (``train.head=sampled``: the
sharded Partial FC head, its row optimiser and per-rank checkpoint), ``snapshots``
(``train.snapshot_every`` and the ``train.max_minutes`` clock).
"""
