"""Studies: many runs, one table — the ``placecell bench`` commands that train.

* :mod:`placecell.studies.runner` — one configuration, resumable: train or resume it in the
  study folder, evaluate its ``last.pt`` once, read its numbers back;
* :mod:`placecell.studies.sweep` (+ ``sweep_report``, its table) — the paper's appendix sweep
  (embedding × decimation × normalisation × seeds);
* :mod:`placecell.studies.quality` — one run's Recall table at every radius, for the docs;
* :mod:`placecell.studies.compare` (+ ``compare_measure``, ``compare_latency``,
  ``compare_collect``, ``compare_report``) — encoder × objective × seed against Scan Context:
  Recall, time to 95 %, seed spread, latency, radius curves;
* :mod:`placecell.studies.holdout` (+ ``holdout_report``) — hold one map out, the all-maps model and
  the ensembles of :mod:`placecell.evaluation.ensemble`;
* :mod:`placecell.studies.cells` (+ ``cells_report``) — cell size h × neighbour-mask radius r;
* :mod:`placecell.studies.head_recall` — the sampled head against the full head over seeds;
* :mod:`placecell.studies.publish` — ``--publish DIR``: a study's table and plots for the docs;
* :mod:`placecell.studies.provenance` — the machine, software and command behind a table.

Every table is computed from the runs' ``metrics.json`` files, never typed in.
"""
