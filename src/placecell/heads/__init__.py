"""Class heads that scale to 10⁶–10⁸ cells: Partial FC with lazy row optimisers.

* :class:`PartialFCHead` — sharded, sampled masked softmax (:mod:`placecell.heads.partial_fc`);
* :class:`RowAdam`, :class:`RowSGD` — optimisers that touch only the sampled rows;
* :func:`reshard` — saved shards to another number of ranks;
* :func:`~placecell.heads.scale_layouts.grid_layout` — synthetic class spaces of 10⁵–10⁸ cells.
"""

from placecell.heads.partial_fc import PartialFCHead
from placecell.heads.shards import reshard, shard_range
from placecell.heads.sparse_optim import RowAdam, RowOptimizer, RowSGD

__all__ = ["PartialFCHead", "RowAdam", "RowOptimizer", "RowSGD", "reshard", "shard_range"]
