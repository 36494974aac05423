"""The ``hrsa`` command line. Thin: every command calls the library and formats the result.

Each topic registers its commands on :data:`app` from its own module (``kin``, ``ik``, ...).
Errors: an :class:`~hrsa_cam.exceptions.InputError` becomes one line on stderr and exit 2;
``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import contextlib
import functools
import sys
from collections.abc import Callable, Iterator
from typing import Any

import typer

from ..exceptions import HrsaError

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
def progress_bar(label: str = "working", *, quiet: bool = False) -> Iterator:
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


def guarded(func: Callable[..., Any]) -> Callable[..., Any]:
    """Run a command; turn unusable input into one line and exit 2 (traceback with --debug)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except typer.Exit:
            raise
        except (HrsaError, ValueError, OSError) as exc:
            if _state["debug"]:
                raise
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            err(f"error: {msg}")
            raise typer.Exit(2) from None

    return wrapper


def command(*args: Any, **kwargs: Any) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``app.command`` with :func:`guarded` error handling."""

    def deco(func: Callable[..., Any]) -> Callable[..., Any]:
        return app.command(*args, **kwargs)(guarded(func))

    return deco


def _load_commands() -> None:
    # Each topic module registers its commands on import; a missing one is a packaging bug.
    import importlib
    import pkgutil

    for mod in sorted(m.name for m in pkgutil.iter_modules(__path__)):
        importlib.import_module(f"{__name__}.{mod}")


def main() -> None:
    """Console entry point."""
    _load_commands()
    # Negative numbers are values, not options (``hrsa fk -0.5 ...``).
    argv = sys.argv[1:]
    app(args=argv, prog_name="hrsa")
