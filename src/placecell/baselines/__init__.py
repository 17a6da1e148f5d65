"""Training-free and published baselines, shaped to plug into the same retrieval and metrics path.

- :mod:`placecell.baselines.scan_context`: Scan Context (Kim & Kim, IROS 2018).

The learned range-image baseline (OverlapTransformer-style) is a model: see
:mod:`placecell.models.range_image`.
"""

from placecell.baselines.scan_context import (
    ScanContext,
    ScanContextDatabase,
    SearchResult,
    shift_distances,
)

__all__ = ["ScanContext", "ScanContextDatabase", "SearchResult", "shift_distances"]
