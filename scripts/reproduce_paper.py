"""Reproduce the paper's Section IV: ``python scripts/reproduce_paper.py [--out DIR]``.

A thin wrapper of ``optdisc reproduce`` (same options); needs optdisc installed
(``pip install -e .``).
"""

import sys

from optdisc.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", *sys.argv[1:]]))
