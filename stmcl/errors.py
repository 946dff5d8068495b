"""User errors of every stage, in one tuple the CLI maps to exit code 2."""

from .bvh import BvhError
from .clouds import CloudError
from .corpus import CorpusError
from .engine.base import EngineError
from .pose import PoseError


class RunError(ValueError):
    """A run folder or stage input that cannot be used (missing stage, finished run, lock)."""


USER_ERRORS = (BvhError, CorpusError, CloudError, EngineError, RunError, PoseError)
