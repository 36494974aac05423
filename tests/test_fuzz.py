"""Fuzzing in the suite (issue 15): hypothesis over the schema's numbers and over structural
mutations of small jobs (tests/fuzzing.py), through the CLI's entry point in-process.

Each case must end in exit 2 with one located line, or in a plan (exit 0/1); never a traceback,
an internal error (exit 3), or a must-fail mutation accepted. About a minute in all; the longer
run with timeouts is bench/fuzz.py.
"""

from __future__ import annotations

import math
import random
from pathlib import Path

import fuzzing
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hrsa_cam.exceptions import JobError
from hrsa_cam.job import parse_job

SITES = {kind: fuzzing.number_sites(fuzzing.base_job(kind)) for kind in sorted(fuzzing.OPERATIONS)}
ALL_SITES = [(kind, path) for kind, paths in SITES.items() for path in paths]

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.booleans(),
    st.sampled_from(fuzzing.EDGE_NUMBERS + fuzzing.INVALID_NUMBERS),
)


@settings(max_examples=400, deadline=None)
@given(site=st.sampled_from(ALL_SITES), value=numbers)
def test_every_number_is_range_checked_at_load(site, value):
    """Loading alone (no planning): an accepted job holds only finite real numbers within
    +-1e6 at the mutated place, and a rejected one says where."""
    kind, path = site
    job = fuzzing.base_job(kind)
    fuzzing.put(job, path, value)
    try:
        spec, _ = parse_job(fuzzing.dump(job), "fuzz.yaml")
    except JobError as exc:
        assert exc.line is not None and str(exc).startswith("fuzz.yaml:")
        assert len(str(exc).splitlines()) == 1 and len(str(exc)) < 300
        return
    assert not isinstance(value, bool) and not isinstance(value, str)
    assert math.isfinite(value) and abs(value) <= 1e6, (path, value)
    got = spec.model_dump()
    for k in path:
        got = got[k]
    assert got == value


@pytest.fixture(scope="module")
def fuzz_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("fuzz")
    fuzzing.write_meshes(folder)
    return folder


@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    seed=st.integers(min_value=0, max_value=2**32 - 1),
    family=st.sampled_from(sorted(set(fuzzing.FAMILIES))),
)
def test_mutated_jobs_through_the_cli(cli, fuzz_folder, seed, family):
    case = fuzzing.mutate(random.Random(seed), family)
    job = fuzz_folder / "job.yaml"
    job.write_text(case.text)
    r = cli("plan", str(job), "-q", "-o", str(fuzz_folder / "out"))
    verdict = fuzzing.judge(case, r.exit_code, r.stderr)
    assert verdict in ("clean", "ok"), (verdict, case.family, case.label, r.stderr[-500:])
