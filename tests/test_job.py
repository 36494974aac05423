"""Job files: schema, validation messages (file:line: key: what), and the built Job."""

from __future__ import annotations

import hashlib
import json
import math
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pydantic
import pytest
import trimesh
import yaml

from hrsa_cam.exceptions import InputError, JobError
from hrsa_cam.job import job_json_schema, load_job, parse_job
from hrsa_cam.job_errors import job_error_from_validation, line_at

if TYPE_CHECKING:
    from conftest import JobFolder

ROOT = Path(__file__).resolve().parents[1]
JOBS = ROOT / "jobs"
EXAMPLES = sorted(JOBS.glob("*.yaml"))

MINIMAL = """\
version: 1
name: t
part:
  mesh: box.stl
operations:
  - name: a
    type: raster
    region:
      center_mm: [0, 0, -50]
      size_mm: [10, 10]
    stepover_mm: 2
    sample_interval_mm: 1
"""


@pytest.fixture
def box_dir(job_folder: JobFolder) -> Path:
    """A job folder holding ``box.stl`` (40 x 40 x 10 mm, centred)."""
    job_folder.mesh(trimesh.creation.box(extents=(40, 40, 10)), "box.stl")
    return job_folder.root


def write(d: Path, text: str, name: str = "job.yaml") -> Path:
    p = d / name
    p.write_text(textwrap.dedent(text))
    return p


def error_of(path: Path) -> JobError:
    with pytest.raises(JobError) as info:
        load_job(path)
    msg = str(info.value)
    assert "\n" not in msg
    return info.value


def test_examples_exist_and_are_commented():
    names = {p.stem for p in EXAMPLES}
    assert {"blade_raster", "bore_inspect", "dome_contour", "fig8_line"} <= names
    for p in EXAMPLES:
        lines = p.read_text().splitlines()
        comments = sum(1 for ln in lines if "#" in ln)
        assert comments >= len(lines) // 3, f"{p.name} is not commented as documentation"


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_examples_load(path: Path):
    job = load_job(path)
    assert job.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert job.operations and job.name == path.stem
    if job.part is not None:
        assert job.part.is_watertight and not job.warnings


def test_minimal_job_defaults(box_dir: Path):
    job = load_job(write(box_dir, MINIMAL))
    np.testing.assert_allclose(job.robot.lengths, [100, 100, 100])
    np.testing.assert_allclose(job.robot.joint_limits, [[-math.pi / 2, math.pi / 2]] * 6)
    np.testing.assert_allclose(job.robot.base, np.eye(4))
    assert job.max_dof == 6
    assert job.tolerances.position_mm > 0 and job.tolerances.axis_rad > 0
    # the part is keep-out by default
    assert len(job.confinement.keep_outs) == 1


def test_base_pose_rpy_and_axes_agree(box_dir: Path):
    rpy = MINIMAL.replace(
        "part:", "robot:\n  base:\n    position_mm: [1, 2, 3]\n    rpy_deg: [30, 0, 0]\npart:"
    )
    T = load_job(write(box_dir, rpy)).robot.base
    # Rotation about x by 30 deg takes z to (0, -sin 30, cos 30).
    np.testing.assert_allclose(T[:3, 2], [0, -0.5, math.sqrt(3) / 2], atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])
    axes = MINIMAL.replace(
        "part:",
        "robot:\n  base:\n    z_axis: [0, -0.5, 0.8660254037844386]\n    x_axis: [1, 0, 0]\npart:",
    )
    T2 = load_job(write(box_dir, axes, "b.yaml")).robot.base
    np.testing.assert_allclose(T2[:3, :3], T[:3, :3], atol=1e-12)


def test_joint_limits_per_joint_and_tool(box_dir: Path):
    text = MINIMAL.replace(
        "part:",
        "robot:\n  joint_limits_deg: [[-10, 10], [-20, 20], [-30, 30], [-40, 40], [-50, 50],"
        " [-60, 60]]\n  tool: {type: ball, radius_mm: 3, offset_mm: [0, 0, 25]}\npart:",
    )
    job = load_job(write(box_dir, text))
    np.testing.assert_allclose(np.degrees(job.robot.joint_limits[:, 1]), [10, 20, 30, 40, 50, 60])
    np.testing.assert_allclose(job.robot.tool[:3, 3], [0, 0, 25])


def test_inch_units_scale_the_part(tmp_path: Path, meshes: Path):
    mesh = meshes / "idler_riser.STL"
    text = MINIMAL.replace("mesh: box.stl", f"mesh: {mesh}\n  units: inch")
    job = load_job(write(tmp_path, text))
    raw = trimesh.load_mesh(mesh)
    np.testing.assert_allclose(job.part.bounds, raw.bounds * 25.4, atol=1e-9)


def test_part_pose_moves_the_mesh(box_dir: Path):
    text = MINIMAL.replace(
        "mesh: box.stl", "mesh: box.stl\n  pose: {position_mm: [0, 0, 100], rpy_deg: [0, 0, 90]}"
    )
    job = load_job(write(box_dir, text))
    np.testing.assert_allclose(job.part.bounds, [[-20, -20, 95], [20, 20, 105]], atol=1e-9)


# --------------------------------------------------------------------------- bad input


def test_malformed_yaml_names_the_line(tmp_path: Path):
    e = error_of(write(tmp_path, "version: 1\nname: t\noperations: [\n  {name: a\n"))
    assert e.file.endswith("job.yaml") and e.line is not None and e.line >= 3
    assert "malformed YAML" in str(e)


def test_empty_file(tmp_path: Path):
    e = error_of(write(tmp_path, ""))
    assert "empty" in str(e) and str(e).startswith(str(tmp_path / "job.yaml"))


def test_list_where_a_mapping_belongs(box_dir: Path):
    e = error_of(write(box_dir, MINIMAL.replace("part:\n  mesh: box.stl", "part:\n  - box.stl")))
    assert e.key == "part" and e.line == 4
    assert "expected a mapping, got a list" in str(e)


def test_top_level_list(tmp_path: Path):
    e = error_of(write(tmp_path, "- 1\n- 2\n"))
    assert "mapping" in str(e) and e.line == 1


def test_unknown_key_is_an_error_with_a_hint(box_dir: Path):
    e = error_of(write(box_dir, MINIMAL.replace("stepover_mm: 2", "stepovr_mm: 2")))
    assert e.key == "operations.0.stepovr_mm" and e.line == 11
    assert "unknown key" in str(e) and "stepover_mm" in str(e)


def test_negative_stepover(box_dir: Path):
    e = error_of(write(box_dir, MINIMAL.replace("stepover_mm: 2", "stepover_mm: -1")))
    where = f"{box_dir / 'job.yaml'}:11: operations.0.stepover_mm"
    assert str(e) == f"{where}: must be between 0.01 and 1000 mm, got -1"


def test_missing_mesh(tmp_path: Path):
    e = error_of(write(tmp_path, MINIMAL))
    assert e.key == "part.mesh" and e.line == 4
    assert "box.stl" in str(e) and "no such mesh file" in str(e)


def test_file_that_is_no_mesh(tmp_path: Path):
    (tmp_path / "box.stl").write_text("this is not a mesh\n")
    e = error_of(write(tmp_path, MINIMAL))
    assert e.key == "part.mesh" and "box.stl" in str(e) and "not a mesh" in str(e)


def test_unknown_operation_type(box_dir: Path):
    e = error_of(write(box_dir, MINIMAL.replace("type: raster", "type: spiral")))
    assert e.key == "operations.0" and "spiral" in str(e) and "raster" in str(e)


def test_wrong_version(box_dir: Path):
    e = error_of(write(box_dir, MINIMAL.replace("version: 1", "version: 2")))
    assert e.key == "version" and e.line == 1


def test_duplicate_operation_names(box_dir: Path):
    ops = MINIMAL.split("operations:\n", 1)[1]
    e = error_of(write(box_dir, MINIMAL + ops))
    assert e.key == "operations.1.name" and "unique" in str(e)


def test_forced_strategy_above_the_cap(box_dir: Path):
    text = MINIMAL.replace("part:", "confinement:\n  max_dof: 2\npart:").replace(
        "type: raster", "type: raster\n    strategy: 6"
    )
    e = error_of(write(box_dir, text))
    assert e.key == "operations.0.strategy" and "max_dof" in str(e)


def test_missing_required_key(box_dir: Path):
    e = error_of(write(box_dir, MINIMAL.replace("    sample_interval_mm: 1\n", "")))
    assert e.key == "operations.0.sample_interval_mm" and "missing" in str(e)


def test_job_errors_are_input_errors(tmp_path: Path):
    with pytest.raises(InputError):
        load_job(tmp_path / "absent.yaml")


def test_parse_job_is_pure_text():
    spec, _ = parse_job(MINIMAL.replace("mesh: box.stl", "mesh: nowhere.stl"), "x.yaml")
    assert spec.operations[0].stepover_mm == 2


# --------------------------------------------------------------------------- schema


def test_schema_forbids_unknown_keys_and_covers_every_example():
    schema = job_json_schema()
    json.dumps(schema)  # serialisable
    assert schema["additionalProperties"] is False
    defs = schema["$defs"]
    assert all(d.get("additionalProperties") is False for d in defs.values() if "properties" in d)
    # Every key used in the examples is a property somewhere in the schema.
    known = set(schema["properties"])
    for d in defs.values():
        known |= set(d.get("properties", {}))

    def keys(node):
        if isinstance(node, dict):
            for k, v in node.items():
                yield k
                yield from keys(v)
        elif isinstance(node, list):
            for v in node:
                yield from keys(v)

    for p in EXAMPLES:
        assert set(keys(yaml.safe_load(p.read_text()))) <= known, p.name


def test_hold_outside_the_joint_limits(box_dir: Path):
    text = MINIMAL.replace(
        "    type: raster", "    type: raster\n    hold_deg: [0, 0, 0, 85, 0, 0]"
    ).replace("part:", "robot:\n  joint_limits_deg: {qd: [-90, 90], qb: [-80, 80]}\npart:")
    e = error_of(write(box_dir, text))
    assert e.key == "operations.0.hold_deg" and "qb2" in str(e) and "85" in str(e)


def test_inspect_rejects_lead(box_dir: Path):
    text = MINIMAL.replace(
        """    type: raster
    region:
      center_mm: [0, 0, -50]
      size_mm: [10, 10]
    stepover_mm: 2
    sample_interval_mm: 1
""",
        """    type: inspect
    targets_mm: [[0, 0, -5]]
    standoff_range_mm: [10, 20]
    axis: {lead_deg: 5}
""",
    )
    e = error_of(write(box_dir, text))
    assert e.key == "operations.0" and "lead_deg" in str(e)


def test_error_mapping_works_for_any_schema():
    # job_errors knows nothing of the job schema: a small model of its own gets the same
    # file:line: key: message, with the hint drawn from that model's keys.
    class Inner(pydantic.BaseModel):
        model_config = pydantic.ConfigDict(extra="forbid")
        radius_mm: float = pydantic.Field(gt=0)

    class Outer(pydantic.BaseModel):
        model_config = pydantic.ConfigDict(extra="forbid")
        items: list[Inner]

    text = "items:\n  - radius_mm: 1\n  - radius_mm: 2\n    radus_mm: 3\n"
    root = yaml.compose(text)
    assert line_at(root, ["items", 1, "radius_mm"]) == 3
    with pytest.raises(pydantic.ValidationError) as info:
        Outer.model_validate(yaml.safe_load(text))
    e = job_error_from_validation(info.value, root, "x.yaml", Outer)
    assert str(e) == "x.yaml:4: items.1.radus_mm: unknown key; did you mean 'radius_mm'?"
