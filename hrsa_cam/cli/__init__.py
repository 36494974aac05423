"""The ``hrsa`` command line. Thin: every command calls the library and formats the result.

Each topic registers its commands on :data:`app` from its own module (``kin``, ``ik``, ...).

Errors (:func:`guarded`): unusable input (an :class:`~hrsa_cam.exceptions.InputError`, an
``OSError`` reading or writing a file, a file that is not UTF-8 text) becomes one line on
stderr and exit 2. Anything else is a bug in hrsa-cam, not the user's fault: one
``internal error: <type>: <message>`` line and exit 3. ``--debug`` adds the traceback.
numpy's ``RuntimeWarning`` lines are silenced inside a command (``--debug`` shows them).
"""

from __future__ import annotations

import contextlib
import functools
import sys
import traceback
import warnings
from collections.abc import Callable, Iterator
from typing import Any, NoReturn

import typer

from ..exceptions import InputError
from ..progress import ProgressFn

__all__ = [
    "EXIT_INPUT",
    "EXIT_INTERNAL",
    "app",
    "command",
    "err",
    "guarded",
    "load_commands",
    "main",
    "progress_bar",
]

#: Exit code of a command whose input is unusable (bad value, unreadable or unwritable file).
EXIT_INPUT = 2
#: Exit code of a command that failed by a bug of its own (an "internal error").
EXIT_INTERNAL = 3

#: Errors that mean the input cannot be used: the project's own, the file system's, and a
#: file that does not decode as UTF-8 text.
INPUT_ERRORS: tuple[type[Exception], ...] = (InputError, OSError, UnicodeDecodeError)

#: typer's (click's) own control flow and usage errors, which typer reports itself.
_CLICK_EXCEPTION = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")
_PASS_THROUGH: tuple[type[Exception], ...] = (typer.Exit, typer.Abort, _CLICK_EXCEPTION)

app = typer.Typer(
    name="hrsa",
    help="CAM for a hyper-redundant snake arm: plan, time, export and verify joint programs.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="markdown",
)

_state = {"debug": False}


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors."),
) -> None:
    """hrsa-cam: units are mm and radians inside, degrees only where named `_deg` or `--degrees`."""
    _state["debug"] = debug


def err(message: str) -> None:
    """One message line on stderr."""
    typer.echo(message, err=True)


@contextlib.contextmanager
def progress_bar(label: str = "working", *, quiet: bool = False) -> Iterator[ProgressFn]:
    """A transient rich progress bar on stderr (stdout carries results and must stay clean for
    ``--json``). Yields ``update(done, total, label)``, the library's progress callback.

    Nothing is drawn with ``quiet`` or when stderr is no terminal (no bar in logs and pipes).
    """
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    if quiet or not console.is_terminal:
        yield lambda done, total, what: None
        return
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    ) as bar:
        task = bar.add_task(label, total=None)

        def update(done: int, total: int, what: str) -> None:
            bar.update(task, completed=done, total=max(total, 1), description=what)

        yield update


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def guarded(func: Callable[..., Any]) -> Callable[..., Any]:
    """Run a command with the CLI's error contract (module docstring).

    :data:`INPUT_ERRORS` become ``error: <message>`` and exit :data:`EXIT_INPUT`; any other
    exception becomes ``internal error: <type>: <message>`` and exit :data:`EXIT_INTERNAL`.
    Both are one line on stderr; with ``--debug`` the traceback comes first. typer's own exits
    and usage errors pass through untouched.
    """

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            with warnings.catch_warnings():
                if not _state["debug"]:
                    # numpy's overflow/invalid-value warnings inside the libraries are no
                    # message for the user: the result is checked, and an error says what
                    # input was wrong. --debug shows them.
                    warnings.simplefilter("ignore", RuntimeWarning)
                return func(*args, **kwargs)
        except _PASS_THROUGH:
            raise
        except INPUT_ERRORS as exc:
            _fail(f"error: {_first_line(exc)}", EXIT_INPUT)
        except Exception as exc:
            hint = "" if _state["debug"] else "; rerun with --debug for the traceback"
            _fail(f"internal error: {type(exc).__name__}: {_first_line(exc)}{hint}", EXIT_INTERNAL)

    return wrapper


def _fail(message: str, code: int) -> NoReturn:
    """Report the exception being handled (traceback only with --debug) and exit ``code``."""
    if _state["debug"]:
        traceback.print_exc(file=sys.stderr)
    err(message)
    raise typer.Exit(code) from None


def command(*args: Any, **kwargs: Any) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``app.command`` with :func:`guarded` error handling."""

    def deco(func: Callable[..., Any]) -> Callable[..., Any]:
        return app.command(*args, **kwargs)(guarded(func))

    return deco


def load_commands() -> None:
    """Import every topic module of this package, which registers its commands on :data:`app`
    (idempotent). A missing one is a packaging bug."""
    import importlib
    import pkgutil

    for mod in sorted(m.name for m in pkgutil.iter_modules(__path__)):
        importlib.import_module(f"{__name__}.{mod}")


def main() -> None:
    """Console entry point."""
    load_commands()
    # Negative numbers are values, not options (``hrsa fk -0.5 ...``).
    argv = sys.argv[1:]
    app(args=argv, prog_name="hrsa")
