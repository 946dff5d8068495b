"""``python -m stmcl``: the ``stmcl`` command line (``stmcl.cli:main``), named ``stmcl`` in its usage lines."""

from stmcl.cli import main

if __name__ == "__main__":
    main(prog_name="stmcl")
