"""Mutations of small job files, and how to judge what `hrsa plan` made of them.

Shared by tests/test_fuzz.py (hypothesis, in-process, about a minute) and bench/fuzz.py (longer,
each case in a forked child with a timeout). A case is a job folder (the job YAML and its
meshes) and whether the mutation makes the job invalid for certain (``must_fail``): a number
that no range admits (NaN, inf, 1e300, a boolean, a quoted number), an unknown key, a key given
twice, an alias, nesting beyond any job's, a name longer than 64 characters, a mesh with NaN
vertices, an empty or missing mesh, a FIFO. The other families (edge numbers, deleted keys,
wrong types, swapped operation types) may be valid or not; only a crash or a hang is wrong.

Verdicts (:func:`judge`): ``clean`` (exit 2, one ``error:`` line, no traceback), ``ok`` (exit 0
or 1, no traceback), ``crash`` (anything else: exit 3, a traceback, a several-line error),
``wrongly accepted`` (``ok`` for a ``must_fail`` case).
"""

from __future__ import annotations

import copy
import math
import os
import random
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
import yaml

HEAD: dict[str, Any] = {
    "version": 1,
    "name": "fz",
    "robot": {
        "lengths_mm": [100, 100, 100],
        "base": {"position_mm": [0, 0, -300], "rpy_deg": [0, 0, 0]},
        "tool": {"type": "ball", "radius_mm": 2, "offset_mm": [0, 0, 0], "axis": [0, 0, 1]},
        "body_radius_mm": 6,
        "limits": {"vel_deg_s": 30, "acc_deg_s2": 150, "jerk_deg_s3": 1500},
    },
    "part": {"mesh": "box.stl", "units": "mm"},
    "confinement": {"clearance_mm": 1, "tip_exempt_mm": 10, "include_part": True, "max_dof": 6},
    "tolerances": {"position_mm": 0.01, "axis_deg": 1, "path_mm": 0.05},
    "feed_mm_s": 5,
    "safe_standoff_mm": 10,
}

#: One small operation of each type on the 40 x 40 x 10 mm box under the arm (the contour runs
#: around the sides, which the arm cannot serve: a plan with exit 1).
OPERATIONS: dict[str, dict[str, Any]] = {
    "raster": {
        "name": "r",
        "type": "raster",
        "hold_deg": [0, 0, 0, 0, 0, 0],
        "region": {"center_mm": [0, 0, -50], "size_mm": [6, 4], "ray_direction": [0, 0, 1]},
        "stepover_mm": 2,
        "sample_interval_mm": 2,
        "pattern_angle_deg": 0,
        "axis": {"mode": "normal", "lead_deg": 0, "tilt_deg": 0},
    },
    "points": {"name": "p", "type": "points", "spots_mm": [[0, 0, -5]], "dwell_s": 0.5},
    "path": {
        "name": "l",
        "type": "path",
        "points_mm": [[-5, 0, -5], [5, 0, -5]],
        "sample_interval_mm": 5,
        "project": True,
        "standoff_mm": 10,
        "feed_mm_s": 4,
    },
    "inspect": {
        "name": "i",
        "type": "inspect",
        "targets_mm": [[0, 0, -5]],
        "standoff_range_mm": [10, 30],
        "dwell_s": 0.1,
        "tolerances": {"position_mm": 0.02, "axis_deg": 2},
    },
    "contour": {
        "name": "c",
        "type": "contour",
        "plane_normal": [0, 0, 1],
        "stepdown_mm": 2,
        "from_mm": -2,
        "to_mm": 2,
        "sample_interval_mm": 20,
    },
}

#: Numbers that no field's range admits (every range lies within +-1e6).
INVALID_NUMBERS: tuple[Any, ...] = (
    math.nan,
    math.inf,
    -math.inf,
    1e308,
    -1e308,
    1e300,
    -1e300,
    1e7,
    -1e7,
    10**400,
    True,
    False,
    "7",
)
#: Numbers at the edges of the numeric range, valid for some fields.
EDGE_NUMBERS: tuple[Any, ...] = (
    0,
    -0.0,
    5e-324,
    -5e-324,
    1e-300,
    2.2250738585072014e-308,
    1e-6,
    -1,
    0.01,
    1e3,
    1e4,
    -1e4,
    1e6,
    90,
    -90,
    89.999999,
    360,
)

FAMILIES: tuple[str, ...] = (
    "in-range-number",
    "in-range-number",
    "in-range-number",
    "invalid-number",
    "edge-number",
    "scaled-number",
    "delete-key",
    "unknown-key",
    "wrong-type",
    "duplicate-key",
    "alias",
    "deep-nesting",
    "long-list",
    "long-string",
    "mesh",
    "swap-type",
    "op-copy",
)

#: Meshes a case may name instead of the box: (file, must the job fail?).
MESHES: tuple[tuple[str, bool], ...] = (
    ("nan.stl", True),
    ("empty.stl", True),
    ("missing.stl", True),
    ("fifo.stl", True),
    ("text.stl", True),
    ("flat.stl", False),
    ("sliver.stl", False),
    ("box.obj", False),
)


@dataclass(frozen=True)
class Case:
    """One mutated job: its YAML text, the family and a short label, and whether it must fail."""

    text: str
    family: str
    label: str
    must_fail: bool


def write_meshes(folder: Path) -> None:
    """The box and the hostile meshes of :data:`MESHES` into ``folder``."""
    with np.errstate(all="ignore"):
        _write_meshes(folder)


def _write_meshes(folder: Path) -> None:
    box = trimesh.creation.box(extents=(40, 40, 10))
    (folder / "box.stl").write_bytes(box.export(file_type="stl"))
    (folder / "box.obj").write_text(box.export(file_type="obj"))
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=20)
    v = sphere.vertices.copy()
    v[3] = np.nan
    v[9, 2] = np.inf
    (folder / "nan.stl").write_bytes(
        trimesh.Trimesh(v, sphere.faces, process=False).export(file_type="stl")
    )
    (folder / "empty.stl").write_bytes(b"")
    (folder / "text.stl").write_text("this is not a mesh\n" * 10)
    flat = trimesh.Trimesh(
        [[-20, -20, -5], [20, -20, -5], [20, 20, -5], [-20, 20, -5]], [[0, 2, 1], [0, 3, 2]]
    )
    (folder / "flat.stl").write_bytes(flat.export(file_type="stl"))
    sliver = trimesh.Trimesh([[0, 0, -5], [40, 0, -5], [20, 1e-9, -5]], [[0, 1, 2]])
    (folder / "sliver.stl").write_bytes(sliver.export(file_type="stl"))
    fifo = folder / "fifo.stl"
    if not fifo.exists():
        os.mkfifo(fifo)


def base_job(kind: str) -> dict[str, Any]:
    """A valid job with one operation of ``kind`` (a key of :data:`OPERATIONS`)."""
    job = copy.deepcopy(HEAD)
    job["operations"] = [copy.deepcopy(OPERATIONS[kind])]
    return job


def sites(data: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[tuple[Any, ...], Any]]:
    """Every ``(path, value)`` in nested data, containers included, depth first."""
    yield path, data
    if isinstance(data, dict):
        for k, v in data.items():
            yield from sites(v, (*path, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield from sites(v, (*path, i))


def number_sites(data: Any) -> list[tuple[Any, ...]]:
    """Paths of every number (not a boolean) in ``data``."""
    return [
        p for p, v in sites(data) if isinstance(v, int | float) and not isinstance(v, bool) and p
    ]


def put(data: Any, path: tuple[Any, ...], value: Any) -> None:
    """Set ``data[path] = value`` in place."""
    for k in path[:-1]:
        data = data[k]
    data[path[-1]] = value


def dump(data: Any) -> str:
    """YAML text of ``data``: floats written so that YAML reads them back (``.nan``, ``.inf``),
    and ints beyond float range kept as digits."""
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=10**6)


def mutate(rng: random.Random, family: str | None = None, kind: str | None = None) -> Case:
    """One random :class:`Case` (of ``family`` and operation ``kind`` if given)."""
    family = family or rng.choice(FAMILIES)
    kind = kind or rng.choice(sorted(OPERATIONS))
    job = base_job(kind)
    return _MUTATORS[family](rng, job)


def _invalid_number(rng: random.Random, job: dict[str, Any]) -> Case:
    path = rng.choice(number_sites(job))
    value = rng.choice(INVALID_NUMBERS)
    if path == ("version",) and value is True:
        value = 1e300
    put(job, path, value)
    return Case(dump(job), "invalid-number", f"{_dotted(path)} = {value!r}"[:80], True)


def _in_range_number(rng: random.Random, job: dict[str, Any]) -> Case:
    """A number the schema admits, drawn log-uniformly over +-[1e-6, 1e6] (up to 30 tries;
    else the base's own value): valid but extreme jobs that reach the planner."""
    from hrsa_cam.exceptions import JobError
    from hrsa_cam.job import parse_job

    path = rng.choice(number_sites(job))
    for _ in range(30):
        value = rng.choice([-1, 1]) * 10.0 ** rng.uniform(-6, 6)
        trial = copy.deepcopy(job)
        put(trial, path, value)
        try:
            parse_job(dump(trial), "fuzz.yaml")
        except JobError:
            continue
        return Case(dump(trial), "in-range-number", f"{_dotted(path)} = {value!r}", False)
    return Case(dump(job), "in-range-number", f"{_dotted(path)} unchanged", False)


def _edge_number(rng: random.Random, job: dict[str, Any]) -> Case:
    path = rng.choice(number_sites(job))
    value = rng.choice(EDGE_NUMBERS)
    put(job, path, value)
    return Case(dump(job), "edge-number", f"{_dotted(path)} = {value!r}", False)


def _scaled_number(rng: random.Random, job: dict[str, Any]) -> Case:
    path = rng.choice(number_sites(job))
    old = job
    for k in path:
        old = old[k]
    value = float(old or 1) * rng.choice([-1, 1]) * 10.0 ** rng.randint(-12, 12)
    put(job, path, value)
    return Case(dump(job), "scaled-number", f"{_dotted(path)} = {value!r}", False)


def _delete_key(rng: random.Random, job: dict[str, Any]) -> Case:
    maps = [(p, v) for p, v in sites(job) if isinstance(v, dict) and v]
    path, m = rng.choice(maps)
    key = rng.choice(sorted(m))
    del m[key]
    return Case(dump(job), "delete-key", f"del {_dotted((*path, key))}", False)


def _unknown_key(rng: random.Random, job: dict[str, Any]) -> Case:
    maps = [(p, v) for p, v in sites(job) if isinstance(v, dict)]
    path, m = rng.choice(maps)
    m[rng.choice(["bogus", "stepover", "Name", "axis_degs", "z"])] = 1
    return Case(dump(job), "unknown-key", f"unknown key in {_dotted(path) or 'top'}", True)


def _wrong_type(rng: random.Random, job: dict[str, Any]) -> Case:
    path, _ = rng.choice([s for s in sites(job) if s[0]])
    value = rng.choice([None, "text", [], {}, [1, 2], {"a": 1}, [[1, 2, 3]], "", "😀" * 3])
    put(job, path, value)
    return Case(dump(job), "wrong-type", f"{_dotted(path)} = {value!r}", False)


def _duplicate_key(rng: random.Random, job: dict[str, Any]) -> Case:
    text = dump(job)
    key = rng.choice(["feed_mm_s: 7", "name: other", "safe_standoff_mm: 12"])
    where = rng.choice(["end", "robot"])
    if where == "robot":
        text = text.replace("  lengths_mm:", "  body_radius_mm: 5\n  lengths_mm:", 1)
        return Case(text, "duplicate-key", "robot.body_radius_mm twice", True)
    return Case(text + key + "\n", "duplicate-key", f"{key.split(':')[0]} twice", True)


def _alias(rng: random.Random, job: dict[str, Any]) -> Case:
    n = rng.choice([1, 4, 15, 30])
    lines = ["a0: &a0 [1, 1, 1, 1]"]
    lines += [f"a{i}: &a{i} [*a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}]" for i in range(1, n)]
    text = dump(job).replace("feed_mm_s:", f"feed_mm_s: *a{n - 1}\nx_feed:", 1)
    return Case("\n".join(lines) + "\n" + text, "alias", f"alias bomb 4^{n}", True)


#: Stands for the nested lists in the dumped text of a deep-nesting case.
_NESTED = "NESTED_HERE_0x5eed"


def _deep_nesting(rng: random.Random, job: dict[str, Any]) -> Case:
    depth = rng.choice([65, 200, 499, 500, 1000, 5000])
    path = rng.choice(number_sites(job))
    nested = "[" * depth + "1" + "]" * depth
    if depth >= 1000:  # the whole document one deep list
        return Case(nested + "\n", "deep-nesting", f"the document nested {depth} deep", True)
    # The nesting is written as text, not dumped: dumping it recursed to the interpreter's
    # limit, and a finalizer that the collector ran there failed unraisably (pytest fails the
    # test for that).
    put(job, path, _NESTED)
    text = dump(job)
    assert text.count(_NESTED) == 1, "the stand-in must be written plain, once"
    text = text.replace(_NESTED, nested)
    return Case(text, "deep-nesting", f"{_dotted(path)} nested {depth} deep", True)


def _long_list(rng: random.Random, job: dict[str, Any]) -> Case:
    lists = [(p, v) for p, v in sites(job) if isinstance(v, list) and p]
    path, lst = rng.choice(lists)
    n = rng.choice([10, 1000, 100_000])
    put(job, path, [lst[0] if lst else 0] * n)
    return Case(dump(job), "long-list", f"{_dotted(path)} x {n}", False)


def _long_string(rng: random.Random, job: dict[str, Any]) -> Case:
    n = rng.choice([65, 300, 10_000])
    where = rng.choice(["name", "operation", "mesh"])
    if where == "name":
        job["name"] = "n" * n
    elif where == "operation":
        job["operations"][0]["name"] = "o" * n
    else:
        job["part"]["mesh"] = "m" * n + ".stl"
    return Case(dump(job), "long-string", f"{where} of {n} characters", True)


def _mesh(rng: random.Random, job: dict[str, Any]) -> Case:
    name, bad = rng.choice(MESHES)
    job["part"]["mesh"] = name
    return Case(dump(job), "mesh", f"part.mesh = {name}", bad)


def _swap_type(rng: random.Random, job: dict[str, Any]) -> Case:
    op = job["operations"][0]
    op["type"] = rng.choice([t for t in OPERATIONS if t != op["type"]])
    return Case(dump(job), "swap-type", f"type -> {op['type']}", False)


def _op_copy(rng: random.Random, job: dict[str, Any]) -> Case:
    n = rng.choice([2, 3, 50])
    ops = job["operations"]
    for i in range(1, n):
        extra = copy.deepcopy(ops[0])
        extra["name"] = f"{extra['name']}{i}" if rng.random() < 0.8 else extra["name"]
        ops.append(extra)
    return Case(dump(job), "op-copy", f"{n} operations", False)


_MUTATORS = {
    "in-range-number": _in_range_number,
    "invalid-number": _invalid_number,
    "edge-number": _edge_number,
    "scaled-number": _scaled_number,
    "delete-key": _delete_key,
    "unknown-key": _unknown_key,
    "wrong-type": _wrong_type,
    "duplicate-key": _duplicate_key,
    "alias": _alias,
    "deep-nesting": _deep_nesting,
    "long-list": _long_list,
    "long-string": _long_string,
    "mesh": _mesh,
    "swap-type": _swap_type,
    "op-copy": _op_copy,
}


def _dotted(path: tuple[Any, ...]) -> str:
    return ".".join(map(str, path))


def judge(case: Case, exit_code: int | None, stderr: str) -> str:
    """``clean``, ``ok``, ``crash``, ``wrongly accepted`` or ``hang`` (``exit_code`` None)."""
    if exit_code is None:
        return "hang"
    lines = [ln for ln in stderr.strip().splitlines() if not ln.startswith("warning: ")]
    if "Traceback" in stderr or "internal error" in stderr:
        return "crash"
    if exit_code == 2:
        ok = len(lines) == 1 and lines[0].startswith("error: ") and len(lines[0]) < 1000
        return "clean" if ok else "crash"
    if exit_code in (0, 1):
        return "wrongly accepted" if case.must_fail else "ok"
    return "crash"


def edge_cases() -> Iterator[Case]:
    """Every number of every base job at the two ends of its range (read off the schema's
    error message for 1e300): valid jobs at the extremes the ranges allow."""
    import re

    from hrsa_cam.exceptions import JobError
    from hrsa_cam.job import parse_job

    for kind in sorted(OPERATIONS):
        base = base_job(kind)
        for path in number_sites(base):
            trial = copy.deepcopy(base)
            put(trial, path, 1e300)
            try:
                parse_job(dump(trial), "edge.yaml")
                continue
            except JobError as exc:
                m = re.search(r"between (\S+) and ([^\s,]+)", str(exc))
            if m is None:
                continue
            for end in (float(m.group(1)), float(m.group(2))):
                job = copy.deepcopy(base)
                put(job, path, end)
                yield Case(dump(job), "range-end", f"{kind}: {_dotted(path)} = {end:g}", False)
