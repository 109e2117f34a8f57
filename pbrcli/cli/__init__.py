"""The ``pbrmap`` command line: thin click commands over the library.

Each command is a module of this package that defines ``command`` (a
``click.Command``); the module name, with ``_`` for ``-``, is the command's
name. Modules are imported only when their command runs (or for ``--help``),
so that ``pbrmap inspect`` does not pay for importing Open3D.
"""

from __future__ import annotations

import importlib
import pkgutil
import signal
import sys
import warnings
from typing import Any

import click

from pbrcli import __version__
from pbrcli.errors import PbrmapError


def _command_modules() -> dict[str, str]:
    names = {}
    for info in pkgutil.iter_modules(__path__):
        if not info.name.startswith("_"):
            names[info.name.replace("_", "-")] = f"{__name__}.{info.name}"
    return names


class _LazyGroup(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(_command_modules())

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        module = _command_modules().get(cmd_name)
        if module is None:
            return None
        cmd = importlib.import_module(module).command
        assert isinstance(cmd, click.Command)
        return cmd


@click.group(cls=_LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="pbrmap")
@click.option("--debug", is_flag=True, help="Show full tracebacks on errors.")
@click.pass_context
def cli(ctx: click.Context, debug: bool) -> None:
    """pbrmap: map precariously balanced rocks from UAV flight logs.

    Typical use: pbrmap inspect LOG; pbrmap replay LOG -o RUN;
    pbrmap reconstruct RUN; pbrmap report RUN.
    """
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


def _debug_requested(argv: list[str]) -> bool:
    return "--debug" in argv


def main(argv: list[str] | None = None) -> Any:
    """Entry point: run the CLI, turning user errors into one line and an exit status."""
    args = sys.argv[1:] if argv is None else list(argv)
    debug = _debug_requested(args)
    try:
        return cli.main(args=args, prog_name="pbrmap", standalone_mode=False)
    except click.exceptions.Abort as exc:
        # click turns an EOFError raised anywhere in a command into Abort, as if the user had
        # pressed Ctrl-D at a prompt; pbrmap has no prompts, so it is a failure to read, not Ctrl-C.
        if isinstance(exc.__context__, EOFError):
            if debug:
                raise exc.__context__ from None
            click.echo(f"pbrmap: internal error: EOFError: {exc.__context__} (a file ended early; "
                       "run with --debug for the traceback)", err=True)
            sys.exit(3)
        click.echo("pbrmap: interrupted", err=True)
        sys.exit(130)
    except KeyboardInterrupt:
        click.echo("pbrmap: interrupted", err=True)
        sys.exit(130)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except PbrmapError as exc:
        if debug:
            raise
        click.echo(f"pbrmap: error: {exc}", err=True)
        sys.exit(exc.exit_code)
    except BrokenPipeError:
        sys.exit(0)
    except Exception as exc:  # a bug: one line unless --debug
        if debug:
            raise
        click.echo(f"pbrmap: internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)", err=True)
        sys.exit(3)


_default_showwarning = warnings.showwarning


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: Any = None, line: str | None = None) -> None:
    """A log's warnings (damage, missing messages) as one line each, as errors are; others as Python shows them."""
    from pbrcli.io.logs_base import LogWarning

    if issubclass(category, LogWarning):
        click.echo(f"pbrmap: warning: {message}", err=True)
    else:
        _default_showwarning(message, category, filename, lineno, file, line)


# Module level, so that reconstruct's spawned workers (which import this module) show them alike.
warnings.showwarning = _show_warning

# SIGTERM behaves like Ctrl-C so that temporary files are cleaned up.
def _on_sigterm(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


signal.signal(signal.SIGTERM, _on_sigterm)
