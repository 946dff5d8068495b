"""End-to-end benchmark: ``python bench/match.py [--corpora shared,x8,120fps] [--repeat N] [--json-out FILE.json]``.

Times ``stmcl match`` as a user runs it (a fresh process per run, ``--images none`` and
``--images all``) beside, in the same run, the OpenCL engine's tile stream alone, the numpy
engine alone and a plain numpy GEMM baseline of the same distance, each in its own child
process (peak RSS is that run's alone), and prints a markdown table. The 120 fps corpus is
synthetic (stmcl.synthetic at 120 fps): the shared BVH files are natively 30 fps. See
stmcl/bench_match.py for what each row and column means.
"""

import sys

from stmcl.bench_match import main

if __name__ == "__main__":
    sys.exit(main())
