"""Benchmark harness: ``python bench/distance.py [--sizes 4000,8000] [--json-out out.json]`` (also ``stmcl bench``:
the same command and options, ``--help`` lists them).

Runs the OpenCL engine, the numpy engine and the direct float64 reference in one run on the
shared corpus (when ../shared is there) and on synthetic corpora of growing size, and prints a
table. See stmcl/bench.py for what each column means.
"""

from stmcl.cli.bench import command

if __name__ == "__main__":
    command(prog_name="bench/distance.py")
