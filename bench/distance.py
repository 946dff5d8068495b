"""Benchmark harness: ``python bench/distance.py [--sizes 4000,8000] [--json out.json]`` (also ``stmcl bench``).

Runs the OpenCL engine, the numpy engine and the direct float64 reference in one run on the
shared corpus (when ../shared is there) and on synthetic corpora of growing size, and prints a
table. See stmcl/bench.py for what each column means.
"""

import sys

from stmcl.bench import main

if __name__ == "__main__":
    sys.exit(main())
