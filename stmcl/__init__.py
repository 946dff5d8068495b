"""stmcl: snap-together motion graphs from motion capture, with OpenCL distance kernels.

The stages as Python functions, with the command line's options by the same names (``--min-gap`` is
``min_gap``), writing the same run folder::

    import stmcl

    stmcl.example_corpus("example/corpus")
    stmcl.match("example/corpus", "example/run", threshold="q0.05")
    stmcl.graph("example/run")
    stmcl.snap("example/run")
    summary = stmcl.synth("example/run", seconds=10, output="example/walk.bvh")

Lengths are in corpus units, times in seconds, D and the threshold in squared corpus units; see
:mod:`stmcl.api` for the functions and their units, README.md ("Python API") for an example.
"""

from ._version import __version__

# the stages' modules are in stmcl.stages: these functions shadow none of them
from .api import (Corpus, CorpusOptions, EngineOptions, GraphOptions, MatchOptions, RunContext,  # noqa: E402
                  SynthMotion, SynthOptions, example_corpus, export, graph, load_corpus, match, open_run, snap,
                  suggest_hubs, synth, view)
from .bvh import BvhError  # noqa: E402
from .corpus import CorpusError  # noqa: E402
from .errors import RunError, StmclError  # noqa: E402
from .stages.export import ExportError  # noqa: E402
from .stages.hubs import GraphError  # noqa: E402
from .stages.match import MatchError  # noqa: E402
from .stages.snap import SnapError  # noqa: E402
from .stages.synth.common import SynthError  # noqa: E402
from .stages.view import ViewError  # noqa: E402

__all__ = [
    "__version__",
    # the stages
    "example_corpus", "load_corpus", "match", "graph", "suggest_hubs", "snap", "synth", "view", "export", "open_run",
    # their options and what they return or take
    "CorpusOptions", "EngineOptions", "MatchOptions", "GraphOptions", "SynthOptions", "SynthMotion", "Corpus",
    "RunContext",
    # errors: StmclError is the base of every one (the command line's exit code 2)
    "StmclError", "RunError", "BvhError", "CorpusError", "MatchError", "GraphError", "SnapError", "SynthError",
    "ViewError", "ExportError",
]
