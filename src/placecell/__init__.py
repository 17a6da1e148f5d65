"""placecell: LiDAR place recognition as classification over grid cells.

One scan's path through the package is its table of contents, one folder per stage:
``data`` (adapters → :class:`~placecell.data.base.ScanRecord`) → ``places`` (protocols: database
and queries; labels: cells and class ids) → ``models`` → ``losses`` → ``training`` (the loop) →
``evaluation`` (index, retrieval, metrics). ``config`` and ``presets`` hold the settings,
``errors`` the errors; ``sim`` writes nuScenes-format worlds that the whole path runs on;
``studies`` and ``cli`` sit on top. :mod:`placecell.pipeline` walks the path for the demo.
"""

__version__ = "0.1.0"
