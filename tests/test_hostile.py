"""Hostile and extreme input (issue 15): every reproducer of the fuzzing run, as a test.

Each case goes through the CLI's entry point in-process and must end in exit 2 with one line
naming the file, key and value (or in a valid output), never a traceback, an "internal error"
or a silent acceptance; the size and depth of each input is bounded so that the test is quick.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

from hrsa_cam.cli import guarded
from hrsa_cam.exceptions import InputError, JobError, MeshError
from hrsa_cam.io import read_limited
from hrsa_cam.job import job_json_schema, load_job, parse_job
from hrsa_cam.job_errors import MAX_YAML_DEPTH
from hrsa_cam.mesh import load_mesh

ROOT = Path(__file__).resolve().parents[1]
JOBS = ROOT / "jobs"
#: The console entry point, run as a subprocess.
ENTRY = "import sys; from hrsa_cam.cli import main; sys.argv[0] = 'hrsa'; main()"


def one_line(result, code: int = 2, *needles: str) -> str:
    """The single stderr line of a failed command, checked for its exit code and needles."""
    assert result.exit_code == code, (result.exit_code, result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr and "internal error" not in result.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.fixture
def blade(tmp_path: Path) -> Path:
    """A copy of the blade example (job and mesh) to mutate."""
    shutil.copy(JOBS / "blade.stl", tmp_path / "blade.stl")
    shutil.copy(JOBS / "blade_raster.yaml", tmp_path / "job.yaml")
    return tmp_path / "job.yaml"


def mutate(job: Path, old: str, new: str) -> Path:
    text = job.read_text()
    assert text.count(old) == 1, old
    job.write_text(text.replace(old, new))
    return job


# --------------------------------------------------------------------------- item 1: ranges

RANGE_CASES = [
    # (old text in blade_raster.yaml, new text, key, needle)
    ("stepover_mm: 6", "stepover_mm: 5e-324", "operations.0.stepover_mm", "0.01 and 1000 mm"),
    ("sample_interval_mm: 4", "sample_interval_mm: 5.0e-324", "sample_interval_mm", "5e-324"),
    (
        "position_mm: [0, -40, -70]",
        "position_mm: [1e308, -40, -70]",
        "base.position_mm.0",
        "1e+308",
    ),
    ("center_mm: [0, 0, 150]", "center_mm: [1.0e+308, 0, 150]", "region.center_mm.0", "10000 mm"),
    ("jerk_deg_s3: 1500", "jerk_deg_s3: 1e308", "limits.jerk_deg_s3", "deg/s^3"),
    ("vel_deg_s: 30", "vel_deg_s: 1e-300", "limits.vel_deg_s", "deg/s"),
    ("acc_deg_s2: 150", "acc_deg_s2: 150e6", "limits.acc_deg_s2", "deg/s^2"),
    ("clearance_mm: 2", "clearance_mm: 1e308", "confinement.clearance_mm", "0 and 100 mm"),
    ("position_mm: 0.01", "position_mm: 1e298", "tolerances.position_mm", "10 mm"),
    ("rpy_deg: [30, 0, 0]", "rpy_deg: [1e6, 0, 0]", "base.rpy_deg.0", "360 deg"),
    ("lengths_mm: [100, 100, 100]", "lengths_mm: [100, 100, 1e-300]", "lengths_mm.2", "mm"),
    ("feed_mm_s: 5", "feed_mm_s: 1e-9", "feed_mm_s", "mm/s"),
    ("lead_deg: 0", "lead_deg: 1e300", "axis.lead_deg", "deg"),
    ("units: mm ", "scale: 1e-300 ", "part.scale", "1e-06"),
]


@pytest.mark.parametrize(("old", "new", "key", "needle"), RANGE_CASES)
def test_numbers_outside_their_range_are_located_errors(cli, blade, old, new, key, needle):
    line = one_line(cli("plan", str(mutate(blade, old, new)), "-q"), 2, key, needle)
    assert re.search(r"job\.yaml:\d+: ", line) and "must be between" in line


def test_dwell_below_the_program_resolution(job_folder, cli):
    job = job_folder.job(
        """\
        version: 1
        name: d
        part: {mesh: box.stl}
        operations:
          - {name: p, type: points, spots_mm: [[0, 0, 5]], dwell_s: 5e-324}
        """
    )
    job_folder.mesh(trimesh.creation.box(extents=(40, 40, 10)), "box.stl")
    one_line(cli("plan", str(job), "-q"), 2, "dwell_s", "must be 0 or between 0.001 and 3600 s")


def test_every_number_in_the_schema_has_a_range():
    """Walk the JSON schema: every number (outside the one-or-six unions' list forms) has a
    minimum and a maximum."""
    schema = job_json_schema()
    missing: list[str] = []

    def walk(node, path):
        if isinstance(node, dict):
            if node.get("type") == "number" and not {"minimum", "maximum"} <= set(node):
                missing.append(path)
            for k, v in node.items():
                walk(v, f"{path}.{k}")
        elif isinstance(node, list):
            for i, v in enumerate(node):
                walk(v, f"{path}[{i}]")

    walk(schema, "$")
    assert not missing, missing


def test_ik_pose_far_away_is_an_input_error(cli):
    r = cli("ik", "--pose", "1e308 0 300", "--task", "position")
    one_line(r, 2, "--pose")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--lengths", "1e308,100,100"), "--lengths"),
        (("--hold-deg", "1e308,0,0,0,0,0"), "--hold-deg"),
        (("--hold-deg", "nan,0,0,0,0,0"), "--hold-deg"),
    ],
)
def test_ik_options_out_of_range(cli, args, needle):
    one_line(cli("ik", "--pose", "100 0 250", "--task", "position", *args), 2, needle)


def test_long_paths_are_cut_in_messages(cli, tmp_path):
    line = one_line(cli("plan", str(tmp_path / ("j" * 5000 + ".yaml")), "-q"), 2, "too long")
    assert len(line) < 300
    r = cli("plan", str(JOBS / "fig8_line.yaml"), "-q", "-o", str(tmp_path / ("o" * 5000)))
    line = one_line(r, 2, "-o ", "cannot create the output folder", "File name too long")
    assert len(line) < 300


def test_a_long_job_name_fails_at_load_time(cli, blade):
    mutate(blade, "name: blade_raster", "name: " + "n" * 10_000)
    line = one_line(cli("plan", str(blade), "-q"), 2, "name", "at most 64 characters")
    assert len(line) < 300


# --------------------------------------------------------------------------- item 2: YAML


def test_alias_bomb_is_refused_quickly_with_a_short_message(cli, tmp_path):
    lines = ["version: 1", "name: bomb", "a0: &a0 [1, 1, 1, 1]"]
    lines += [f"a{i}: &a{i} [*a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}]" for i in range(1, 16)]
    path = tmp_path / "bomb.yaml"
    path.write_text("\n".join(lines) + "\n")
    line = one_line(cli("plan", str(path), "-q"), 2, "bomb.yaml:4", "aliases")
    assert len(line) < 300


def test_a_merge_key_alias_is_refused_too():
    with pytest.raises(JobError, match="aliases"):
        parse_job("base: &b {x: 1}\nother:\n  <<: *b\n", "j.yaml")


@pytest.mark.parametrize("opener", ["[", "{a: ", "- "])
def test_deep_nesting_is_an_error_not_a_recursion_error(tmp_path, cli, opener):
    depth = 1000
    if opener == "- ":
        text = "".join("  " * i + "-\n" for i in range(depth))
    else:
        text = opener * depth + "1" + ("]" if opener == "[" else "}") * depth + "\n"
    path = tmp_path / "deep.yaml"
    path.write_text(text)
    one_line(cli("plan", str(path), "-q"), 2, "deep.yaml", f"deeper than {MAX_YAML_DEPTH}")


def test_yaml_1_2_exponents_are_numbers():
    spec, _ = parse_job(
        (JOBS / "fig8_line.yaml").read_text().replace("position_mm: 0.001", "position_mm: 1e-3"),
        "fig8.yaml",
    )
    assert spec.tolerances.position_mm == 1e-3


def test_special_files_are_refused_without_reading(cli, tmp_path):
    fifo = tmp_path / "job.yaml"
    os.mkfifo(fifo)
    one_line(cli("plan", str(fifo), "-q"), 2, "not a regular file")
    one_line(cli("plan", "/dev/zero", "-q"), 2, "/dev/zero", "not a regular file")
    one_line(cli("plan", "/dev/urandom", "-q"), 2, "not a regular file")
    one_line(cli("plan", str(tmp_path), "-q"), 2)


def test_verify_refuses_special_files_without_reading(cli, tmp_path):
    # verify read a program whole: /dev/zero or a FIFO never ended (issue 15, item 2)
    fifo = tmp_path / "prog.ngc"
    os.mkfifo(fifo)
    one_line(cli("verify", str(fifo)), 2, "prog.ngc", "not a regular file")
    one_line(cli("verify", "/dev/zero"), 2, "/dev/zero", "not a regular file")
    one_line(cli("verify", str(tmp_path / "missing.ngc")), 2, "missing.ngc", "no such program")


def test_read_limited_caps_the_size(tmp_path):
    p = tmp_path / "big.yaml"
    p.write_bytes(b"x" * 1001)
    with pytest.raises(InputError, match="1001 bytes, more than the cap of 1000"):
        read_limited(p, 1000, "job file")
    assert read_limited(p, 1001, "job file") == b"x" * 1001
    with pytest.raises(InputError, match="no such job file"):
        read_limited(tmp_path / "none", 10, "job file")


def test_a_mesh_that_is_a_fifo_is_refused(blade):
    os.mkfifo(blade.parent / "fifo.stl")
    mutate(blade, "mesh: blade.stl", "mesh: fifo.stl")
    with pytest.raises(JobError, match="not a regular file"):
        load_job(blade)


# --------------------------------------------------------------------------- item 3: silent


def test_duplicate_keys_are_errors(cli, blade):
    mutate(blade, "  axis_deg: 0.5 ", "  axis_deg: 0.5\n  axis_deg: 999999 ")
    one_line(cli("plan", str(blade), "-q"), 2, "job.yaml:", "'axis_deg' appears twice")


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("axis_deg: 0.5 ", "axis_deg: true ", "tolerances.axis_deg"),
        ("lengths_mm: [100, 100, 100]", "lengths_mm: [100, 100, true]", "lengths_mm.2"),
        ("stepover_mm: 6", 'stepover_mm: "6"', "stepover_mm"),
        ("include_part: true ", "include_part: 1 ", "include_part"),
        ("version: 1", "version: true", "version"),
    ],
)
def test_booleans_are_not_numbers_nor_numbers_booleans(cli, blade, old, new, key):
    one_line(cli("plan", str(mutate(blade, old, new)), "-q"), 2, key)


def _nan_sphere(path: Path) -> Path:
    m = trimesh.creation.icosphere(subdivisions=3, radius=30)
    v = m.vertices.copy()
    v[5] = np.nan
    v[7, 1] = np.inf
    trimesh.Trimesh(v, m.faces, process=False).export(path)
    return path


@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply"])
def test_meshes_with_nan_vertices_are_errors(tmp_path, suffix):
    with pytest.raises(MeshError, match="vertices hold NaN or infinity"):
        load_mesh(_nan_sphere(tmp_path / f"nan{suffix}"))


def test_flat_two_triangle_part_plans_without_networkx(cli, job_folder):
    flat = trimesh.Trimesh(
        [[-50, -50, 100], [50, -50, 100], [50, 50, 100], [-50, 50, 100]], [[0, 2, 1], [0, 3, 2]]
    )
    job_folder.mesh(flat, "flat.stl")
    job = job_folder.job(
        """\
        version: 1
        name: flat
        robot: {base: {position_mm: [0, 0, -150]}}
        part: {mesh: flat.stl}
        confinement: {include_part: false}
        operations:
          - name: r
            type: raster
            strategy: 6
            region: {center_mm: [0, 0, 100], size_mm: [10, 10]}
            stepover_mm: 5
            sample_interval_mm: 5
        """
    )
    r = cli("plan", str(job), "-q", "--json")
    assert r.exit_code in (0, 1), (r.exit_code, r.stderr)
    assert "internal error" not in r.stderr and "Traceback" not in r.stderr
    assert json.loads(r.stdout)["operations"][0]["points"] > 0


# --------------------------------------------------------------------------- item 5: messages


def test_no_runtime_warning_reaches_stderr(cli, job_folder):
    """A region that misses the part raises numpy warnings inside trimesh's ray cast."""
    flat = trimesh.Trimesh(
        [[-50, -50, 100], [50, -50, 100], [50, 50, 100], [-50, 50, 100]], [[0, 1, 2], [0, 2, 3]]
    )
    job_folder.mesh(flat, "flat.stl")
    job = job_folder.job(
        """\
        version: 1
        name: flat
        part: {mesh: flat.stl}
        confinement: {include_part: false}
        operations:
          - name: r
            type: raster
            region: {center_mm: [0, 0, 0], size_mm: [20, 20]}
            stepover_mm: 5
            sample_interval_mm: 5
        """
    )
    r = subprocess.run(
        [sys.executable, "-W", "default", "-c", ENTRY, "plan", str(job), "-q"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "operations.0" in r.stderr, r.stderr


def test_guarded_commands_silence_runtime_warnings():
    def noisy() -> int:
        warnings.warn("overflow encountered in multiply", RuntimeWarning, stacklevel=1)
        return 7

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        assert guarded(noisy)() == 7
        assert not seen
        noisy()  # outside a command (a test, a notebook) the warning is still there
        assert [w.category for w in seen] == [RuntimeWarning]


def test_a_mesh_name_too_long_names_the_key(cli, blade):
    mutate(blade, "mesh: blade.stl", "mesh: " + "m" * 300 + ".stl")
    line = one_line(cli("plan", str(blade), "-q"), 2, "part.mesh")
    assert len(line) < 500


def test_output_folder_errors_name_the_option(cli):
    r = cli("plan", str(JOBS / "fig8_line.yaml"), "-q", "-o", "/proc/nope")
    one_line(r, 2, "-o /proc/nope", "cannot create the output folder")


def test_an_output_folder_that_is_a_file(cli, tmp_path):
    (tmp_path / "file").write_text("x")
    r = cli("plan", str(JOBS / "fig8_line.yaml"), "-q", "-o", str(tmp_path / "file"))
    one_line(r, 2, "-o ", "output folder")


def test_every_error_is_input_error_not_bare_value_error():
    """Messages without a where (numpy's `x must contain at least 2 elements`) come from the
    ranges' absence; with them, the schema stops such values first."""
    with pytest.raises(JobError):
        parse_job(
            (JOBS / "fig8_line.yaml")
            .read_text()
            .replace("sample_interval_mm: 1 ", "sample_interval_mm: 5000 "),
            "fig8.yaml",
        )


def test_command_line_of_the_entry_point_is_clean(tmp_path):
    """Through the real console script: one line, no warnings, exit 2."""
    job = tmp_path / "j.yaml"
    job.write_text("version: 1\nname: x\nfeed_mm_s: .nan\noperations: []\n")
    r = subprocess.run(
        [sys.executable, "-c", ENTRY, "plan", str(job)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr


# --------------------------------------------------------------------------- item 6: output sets

NAMES = ("j.ngc", "j.tendons.csv", "j.report.csv", "j.summary.json")


class _FakeResult:
    """What write_outputs reads of a JobResult: a version of each file, with or without a
    program (an unserved plan has none)."""

    def __init__(self, version: str, served: bool) -> None:
        self.plan = type("P", (), {"job": type("J", (), {"name": "j"})()})()
        text = f"program {version}\n"
        self.export = type("E", (), {"chunks": lambda _: iter([text])})() if served else None
        self.accepted = served  # verify accepted the program in memory
        self._v = version

    def report_chunks(self):
        return iter([f"report {self._v}\n"])

    def summary_json(self) -> str:
        return json.dumps({"version": self._v, "within_tolerance": self.export is not None})


def _visible(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if not p.name.startswith(".")}


def _reference(tmp: Path, *results: _FakeResult) -> dict[str, bytes]:
    from hrsa_cam.pipeline import write_outputs

    for r in results:
        write_outputs(r, tmp)  # type: ignore[arg-type]
    return _visible(tmp)


def _killed_write(folder: Path, result: _FakeResult, k: int) -> bool:
    """write_outputs in a forked child that SIGKILLs itself at its k-th file write or rename;
    True if it was killed (False: it finished before the k-th)."""
    import signal

    from hrsa_cam import io as hio
    from hrsa_cam.pipeline import write_outputs

    pid = os.fork()
    if pid == 0:  # the child: count the writes and renames, die at the k-th
        try:
            count = [0]

            def hook(orig):
                def f(*a, **kw):
                    count[0] += 1
                    if count[0] == k:
                        os.kill(os.getpid(), signal.SIGKILL)
                    return orig(*a, **kw)

                return f

            os.replace = hook(os.replace)  # type: ignore[assignment]
            hio._write_synced = hook(hio._write_synced)  # type: ignore[attr-defined]
            write_outputs(result, folder)  # type: ignore[arg-type]
        finally:
            os._exit(0)
    _, status = os.waitpid(pid, 0)
    return os.WIFSIGNALED(status)


@pytest.mark.parametrize("served", [True, False], ids=["re-plan", "unserved-re-plan"])
def test_a_kill_during_the_write_leaves_the_old_or_the_new_set(tmp_path, served):
    from hrsa_cam.io import manifest_problems, recover_file_set

    old_r, new_r = _FakeResult("1", True), _FakeResult("2", served)
    old = _reference(tmp_path / "ref_old", old_r)
    new = _reference(tmp_path / "ref_new", old_r, new_r)
    assert old != new
    kills = 0
    for k in range(1, 30):
        folder = tmp_path / f"k{k}"
        _reference(folder, old_r)
        if not _killed_write(folder, new_r, k):
            break
        kills += 1
        seen = _visible(folder)
        if seen not in (old, new):
            # Mixed for the moment: the summary on disk must not vouch for it.
            summary = json.loads(seen["j.summary.json"])
            assert manifest_problems(folder, summary["outputs"]), (k, sorted(seen))
        recover_file_set(folder, "j", NAMES)  # what the next run does first
        assert _visible(folder) in (old, new), (k, sorted(_visible(folder)))
        assert not [p.name for p in folder.iterdir() if p.name.startswith(".")]
    assert kills >= 6  # four staged writes, the journal, and the renames were all hit


def test_an_unserved_re_plan_retires_the_old_program(tmp_path):
    from hrsa_cam.io import manifest_problems

    _reference(tmp_path, _FakeResult("1", True), _FakeResult("2", False))
    files = _visible(tmp_path)
    assert "j.ngc" not in files and files["j.ngc.stale"] == b"program 1\n"
    summary = json.loads(files["j.summary.json"])
    assert summary["outputs"]["j.ngc"] is None and not summary["within_tolerance"]
    assert manifest_problems(tmp_path, summary["outputs"]) == []
    shutil.copy(tmp_path / "j.ngc.stale", tmp_path / "j.ngc")  # someone puts it back
    assert manifest_problems(tmp_path, summary["outputs"]) == [
        "j.ngc: present, but the latest plan wrote none (stale)"
    ]
    _reference(tmp_path, _FakeResult("3", True))  # served again: the stale copy goes
    assert sorted(_visible(tmp_path)) == ["j.ngc", "j.report.csv", "j.summary.json"]


def test_the_manifest_names_every_file_with_its_sha256(tmp_path):
    import hashlib

    files = _reference(tmp_path, _FakeResult("1", True))
    outputs = json.loads(files["j.summary.json"])["outputs"]
    assert outputs == {
        "j.ngc": hashlib.sha256(files["j.ngc"]).hexdigest(),
        "j.report.csv": hashlib.sha256(files["j.report.csv"]).hexdigest(),
        "j.tendons.csv": None,
    }
    (tmp_path / "j.ngc").write_text("program edited\n")
    from hrsa_cam.io import manifest_problems

    assert manifest_problems(tmp_path, outputs) == [
        "j.ngc: not the file the latest plan wrote (SHA-256 differs)"
    ]


def test_stale_temporaries_are_cleaned_at_the_next_run(tmp_path):
    _reference(tmp_path, _FakeResult("1", True))
    (tmp_path / ".j.ngc.k2x9.tmp").write_text("partial")
    (tmp_path / ".j.staging").mkdir()
    (tmp_path / ".j.staging" / "j.ngc").write_text("half")  # no journal: undone
    (tmp_path / ".other.ngc.a.tmp").write_text("another job's")
    _reference(tmp_path, _FakeResult("2", True))
    hidden = sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("."))
    assert hidden == [".other.ngc.a.tmp"]
    assert (tmp_path / "j.ngc").read_text() == "program 2\n"


# --------------------------------------------------------------------------- item 2: the budget


@pytest.mark.parametrize("name", ["blade_raster", "bore_inspect", "dome_contour", "fig8_line"])
def test_the_point_estimate_bounds_the_golden_plans(name):
    """The golden summaries (tests/golden/) hold the points each operation really had."""
    from hrsa_cam.job import estimate_points

    est = estimate_points(load_job(JOBS / f"{name}.yaml"))
    real = [
        o["points"]
        for o in json.loads((ROOT / "tests/golden" / f"{name}.summary.json").read_text())[
            "operations"
        ]
    ]
    assert all(r <= e <= 3 * r + 3 for e, r in zip(est, real, strict=True)), (est, real)


def test_a_huge_job_is_refused_up_front_with_its_estimate(cli, blade):
    mutate(blade, "stepover_mm: 6", "stepover_mm: 0.01")
    mutate(blade, "sample_interval_mm: 4", "sample_interval_mm: 0.01")
    line = one_line(cli("plan", str(blade), "-q"), 2, "operations.0", "--max-points")
    # 6403 points a line (6401 samples, approach, retract) times 3601 lines
    assert "about 23,057,203 tool-path points" in line and "budget of 50,000" in line
    line = one_line(cli("plan", str(blade), "-q", "--max-points", "1000000"), 2)
    assert "budget of 1,000,000" in line


def test_max_points_lets_a_job_over_the_default_through(cli, blade):
    from hrsa_cam.job import check_budget

    job = load_job(blade)
    assert check_budget(job, 133) == (133,)
    with pytest.raises(JobError, match="about 133 tool-path points"):
        check_budget(job, 132)


@pytest.mark.parametrize(
    "text",
    [
        "version: 1\nname: a\nrobot: {" + "k" * 1000 + ": 1}\noperations: []\n",
        "version: 1\nname: a\noperations:\n  - {name: o, type: " + "t" * 10_000 + "}\n",
        "version: 1\nname: a\noperations: ['" + "q" * 10_000 + "']\n",
        "version: 1\nname: '" + "q" * 10_000 + "'\noperations: []\n",
    ],
    ids=["long-key", "long-type", "long-item", "long-name"],
)
def test_no_message_quotes_a_whole_long_value(text):
    with pytest.raises(JobError) as exc:
        parse_job(text, "j.yaml")
    assert len(str(exc.value)) < 300, str(exc.value)[:400]


def test_a_program_beside_a_newer_summary_is_told_stale(tmp_path):
    from hrsa_cam.io import program_set_problems

    _reference(tmp_path, _FakeResult("1", True))
    assert program_set_problems(tmp_path / "j.ngc") == []
    _reference(tmp_path, _FakeResult("2", False))
    shutil.copy(tmp_path / "j.ngc.stale", tmp_path / "j.ngc")
    assert program_set_problems(tmp_path / "j.ngc") == [
        "j.ngc: present, but the latest plan wrote none (stale)"
    ]
    alone = tmp_path / "copy" / "j.ngc"
    alone.parent.mkdir()
    shutil.copy(tmp_path / "j.ngc", alone)
    assert program_set_problems(alone) == []  # no summary beside it: judged by its contents


def test_a_job_file_over_the_cap_is_refused_before_parsing(cli, tmp_path):
    from hrsa_cam.io import MAX_JOB_BYTES

    big = tmp_path / "big.yaml"
    with open(big, "wb") as fh:
        fh.truncate(MAX_JOB_BYTES + 1)  # sparse: no time or disk spent
    one_line(cli("plan", str(big), "-q"), 2, "big.yaml", f"more than the cap of {MAX_JOB_BYTES}")
