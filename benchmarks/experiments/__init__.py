"""The experiments that make the numbers of docs/results/: ``python -m benchmarks.experiments.NAME``.

Each runs by hand (minutes to hours; most through a running mesh, ``make up``, read from the
LMDPGN_* environment) and writes what it printed as a page, ``--out PATH`` (default
``docs/results/{NAME}.md``, ``table-i.md`` for ``table_i_seeds``), headed by the exact command
that made it (benchmarks/page.py).
"""
