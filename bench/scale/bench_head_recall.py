"""Recall@1 of the sampled head against the full head: ``placecell bench head-recall``.

The study lives in :mod:`placecell.studies.head_recall`; this script runs it with the same
arguments, for the scale benchmarks beside it::

    .venv/bin/python bench/scale/bench_head_recall.py --dataroot worlds/bench --seeds 2
"""

from placecell.studies.head_recall import run_script

if __name__ == "__main__":
    run_script()
