"""Shared fixtures: the real meshes beside the checkout, the CLI, and temporary job folders.

- ``meshes``: ``../shared/meshes`` from the repository root (real CAD meshes nobody here
  made); a test that asks for it is skipped cleanly where the folder is absent (a user's
  checkout).
- ``cli``: run ``hrsa ...`` in-process through typer's runner, every command registered;
  returns the result with ``exit_code``, ``stdout`` and ``stderr`` apart.
- ``job_folder``: an empty temporary folder to put meshes and job files in.
"""

from __future__ import annotations

import textwrap
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import trimesh
import yaml
from typer.testing import CliRunner, Result

from hrsa_cam.cli import app, load_commands

ROOT = Path(__file__).resolve().parents[1]
#: The shared meshes (see their README), outside the repository.
MESHES = ROOT.parent / "shared" / "meshes"


@pytest.fixture(scope="session")
def meshes() -> Path:
    """The shared mesh folder; skips the test where it is absent."""
    if not MESHES.is_dir():
        pytest.skip(f"shared meshes not present ({MESHES})")
    return MESHES


CliFn = Callable[..., Result]


@pytest.fixture(scope="session")
def cli() -> CliFn:
    """``cli("fk", "0", ...)`` runs ``hrsa fk 0 ...`` in-process and returns the result."""
    load_commands()
    runner = CliRunner()

    def run(*args: str) -> Result:
        return runner.invoke(app, list(args), prog_name="hrsa")

    return run


@dataclass(frozen=True)
class JobFolder:
    """A temporary folder holding a job file and its meshes."""

    root: Path

    def mesh(self, mesh: trimesh.Trimesh, name: str = "part.stl") -> Path:
        """Write ``mesh`` (STL by the name's suffix) into the folder; returns its path."""
        path = self.root / name
        path.write_bytes(mesh.export(file_type=path.suffix.lstrip(".").lower()))
        return path

    def job(self, content: str | Mapping[str, Any], name: str = "job.yaml") -> Path:
        """Write a job file: YAML text (dedented) or a mapping (dumped in key order)."""
        path = self.root / name
        if isinstance(content, str):
            path.write_text(textwrap.dedent(content))
        else:
            path.write_text(yaml.safe_dump(dict(content), sort_keys=False))
        return path


@pytest.fixture
def job_folder(tmp_path: Path) -> JobFolder:
    """An empty :class:`JobFolder` under pytest's ``tmp_path``."""
    return JobFolder(tmp_path)
