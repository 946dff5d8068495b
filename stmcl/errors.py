"""The project's user errors: every stage's error class derives from StmclError, which the CLI maps to exit
code 2 (a message, no traceback). A leaf module: it imports nothing of the project, so any module can."""


class StmclError(ValueError):
    """Bad input or a bad environment for some stage: the user can fix it, no traceback is due."""


class RunError(StmclError):
    """A run folder or stage input that cannot be used (missing stage, finished run, lock)."""


USER_ERRORS = (StmclError,)


__all__ = ["RunError", "StmclError", "USER_ERRORS"]
