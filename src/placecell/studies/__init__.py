"""Studies: many runs, one table. ``placecell bench sweep`` and ``placecell bench quality``.

* :mod:`placecell.studies.runner` — one configuration, resumable: train or resume it in the
  study folder, evaluate its ``last.pt`` once, read its numbers back;
* :mod:`placecell.studies.sweep` — the paper's appendix sweep (embedding × decimation ×
  normalisation × seeds) and its table;
* :mod:`placecell.studies.quality` — one run's Recall table at every radius, for BENCHMARKS.md;
* :mod:`placecell.studies.provenance` — the machine, software and command behind a table.

Every table is computed from the runs' ``metrics.json`` files, never typed in.
"""
