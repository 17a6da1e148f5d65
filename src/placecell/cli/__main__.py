"""``python -m placecell.cli …`` = ``placecell …`` (also ``torchrun -m placecell.cli train …``)."""

from placecell.cli import main

main()
