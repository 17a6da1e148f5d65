"""Class heads that scale to 10⁶–10⁸ cells: Partial FC with lazy row optimisers.

* :class:`PartialFCHead` — sharded, sampled masked softmax
  (:mod:`placecell.models.partial_fc.head`);
* :class:`RowAdam`, :class:`RowSGD` — optimisers that touch only the sampled rows;
* :func:`reshard` — saved shards to another number of ranks;
* :func:`~placecell.models.partial_fc.scale_layouts.grid_layout` — synthetic class spaces of 10⁵–10⁸
  cells.
"""

from placecell.models.partial_fc.head import PartialFCHead
from placecell.models.partial_fc.shards import reshard, shard_range
from placecell.models.partial_fc.sparse_optim import RowAdam, RowOptimizer, RowSGD

__all__ = ["PartialFCHead", "RowAdam", "RowOptimizer", "RowSGD", "reshard", "shard_range"]
