"""What the commands share besides their options (those are declared on the stages' option dataclasses:
cli/fields.py): the progress bar."""

import sys

import click


class progress_bar:
    """A click progress bar on stderr (never stdout: it would corrupt --json); silent with -q."""

    def __init__(self, length, label, quiet):
        self.length, self.label, self.quiet = length, label, quiet

    def __enter__(self):
        def wrap(items, length=None):
            if self.quiet or not sys.stderr.isatty():  # batch jobs and cron: no bar in their logs
                return items
            self._bar = click.progressbar(items, length=length or self.length, label=self.label, file=sys.stderr)
            return self._iterate(items)
        self._bar = None
        return wrap

    def _iterate(self, items):
        with self._bar as bar:
            yield from bar

    def __exit__(self, *exc):
        return False
