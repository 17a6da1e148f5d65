"""placecell: LiDAR place recognition as classification over grid cells.

One scan's path through the package is its table of contents:
``data`` (adapters → :class:`~placecell.data.base.ScanRecord`) → ``protocols`` (database / queries)
→ ``labels`` (cells, class ids) → ``models`` → ``losses`` → ``train`` → ``index`` → ``evaluate``.
The ``sim`` package writes nuScenes-format worlds that the whole path runs on.
"""

__version__ = "0.1.0"
