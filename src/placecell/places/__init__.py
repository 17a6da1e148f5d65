"""Places: poses become cells and class ids, scans become database and queries.

``labels`` (cells ``(⌊x/h⌋, ⌊y/h⌋, map)``, the lexicographic class ids φ / φ⁻¹ and the neighbour
table), ``protocols`` (paper, lcpr, autoplace and holdout splits) and ``table1`` (the paper's
Table 1 of any split, ``placecell stats``).
"""
