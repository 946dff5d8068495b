"""The ``stmcl`` command line: one module per subcommand, thin over the library."""

from __future__ import annotations

import logging
import signal
import threading

import click

from stmcl.errors import USER_ERRORS

from . import bench, devices, example_corpus, export, graph, match, snap, synth, view
from .verbosity import configure_logging, count_options, verbosity, verbosity_options

log = logging.getLogger("stmcl")


class Terminated(KeyboardInterrupt):
    """SIGTERM (what batch schedulers send at wall time), raised where the process is, so that every
    stage cleans up as it does for Ctrl-C: partial folders removed, the run lock released."""


def _on_sigterm(signum, frame):
    raise Terminated()


class StmclGroup(click.Group):
    """Maps library errors to exit codes: bad input and the environment's errors (OSError: a path that
    cannot be made, permissions, a full disk) 2, with a message and no traceback; bugs 1."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except USER_ERRORS as exc:
            click.echo(f"stmcl: error: {exc}", err=True)
            ctx.exit(2)
        except (click.exceptions.Exit, click.exceptions.Abort, click.ClickException):
            raise
        except OSError as exc:  # the user's environment (a path, permissions, a full disk), not a bug
            where = " -> ".join(repr(f) for f in (exc.filename, exc.filename2) if f is not None)
            click.echo(f"stmcl: error: {where + ': ' if where else ''}{exc.strerror or exc}", err=True)
            if log.isEnabledFor(logging.INFO):  # -v
                log.exception("environment error")
            ctx.exit(2)
        except Terminated:
            click.echo("stmcl: terminated (SIGTERM); cleaned up as for Ctrl-C", err=True)
            ctx.exit(143)
        except KeyboardInterrupt:
            click.echo("stmcl: interrupted", err=True)
            ctx.exit(130)
        except Exception as exc:  # a bug: say so, keep the traceback for -v
            if log.isEnabledFor(logging.INFO):  # -v
                log.exception("internal error")
            click.echo(f"stmcl: internal error: {type(exc).__name__}: {exc} (rerun with -v for the traceback)",
                       err=True)
            ctx.exit(1)


@click.group(cls=StmclGroup, context_settings={"help_option_names": ["-h", "--help"]})
@count_options
@click.version_option(package_name="stmcl")
@click.pass_context
def main(ctx):
    """Snap-together motion graphs from motion capture.

    -q and -v work here and after any subcommand (stmcl -q match … or stmcl match … -q); their counts add up.
    """
    configure_logging(verbosity(ctx))  # again in each subcommand, with its own -q/-v added
    if threading.current_thread() is threading.main_thread():  # signal handlers live on the main thread
        signal.signal(signal.SIGTERM, _on_sigterm)


def _register():
    for module in (example_corpus, devices, match, graph, snap, synth, view, export, bench):
        main.add_command(verbosity_options(module.command))


_register()
