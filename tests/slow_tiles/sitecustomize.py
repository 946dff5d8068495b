"""Test-only, outside the package: a Python started with this folder on PYTHONPATH and STMCL_TEST_TILE_DELAY set
(seconds) sleeps that long in every tile it computes, so that a test can kill a run, or one of its Dask workers,
in the middle of its distance stage (tests/conftest.py ``slow_tiles_env``). Worker processes inherit both."""

import os

_delay = float(os.environ.get("STMCL_TEST_TILE_DELAY") or 0)
if _delay > 0:
    import time

    import stmcl.tiles

    _tile_result = stmcl.tiles.tile_result

    def _slow_tile_result(*args, **kwargs):
        time.sleep(_delay)
        return _tile_result(*args, **kwargs)

    stmcl.tiles.tile_result = _slow_tile_result  # before stmcl.cluster binds the name: this runs at start-up
