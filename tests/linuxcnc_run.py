"""Run one program headless in LinuxCNC and sample what the controller commands.

A harness module for ``tests/test_linuxcnc.py`` and ``bench/linuxcnc.py``, not a test file.

How (as LinuxCNC's own ``tests/`` do it): the machine configuration comes from
:class:`hrsa_cam.linuxcnc.MachineConfig` with two additions, a user-interface script and a HAL
file. The HAL file loads the ``sampler`` component on the servo thread, fed by every joint's
position command and ``motion.program-line``, and starts ``halsampler`` to copy its FIFO to a
file: one line per servo period, tagged with the sample number, so a lost sample shows as a
gap. ``linuxcnc -r hrsa.ini`` starts the realtime part and then the script
(``[DISPLAY] DISPLAY``), which runs under the system ``python3`` with LinuxCNC's ``linuxcnc``
module: e-stop reset, machine on, home (``HOME_SEARCH_VEL = 0`` homes in place), open and run
the program, poll until the interpreter is idle, collect the error channel, write its
findings as JSON and exit; LinuxCNC then shuts down.

Constraints met here:

- LinuxCNC runs one instance per machine: it keeps ``/tmp/linuxcnc.lock`` and, finding one,
  kills the other instance by process name. A run waits for that lock to go (or gives up with
  :class:`Busy`), and our own runs are serialised with an ``flock``. On a timeout only our own
  process group is stopped.
- As root, ``rtapi_app`` refuses to run unless ``RTAPI_UID`` names a non-root user, and its
  FIFO must then be in a directory that user can write: the run uses ``nobody`` and a
  temporary directory owned by it (an ``RTAPI_UID`` already set is kept).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import pwd
import re
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from hrsa_cam.linuxcnc import SERVO_PERIOD_NS, MachineConfig
from hrsa_cam.robot import Robot

#: LinuxCNC's own lock file (the launcher's), and ours.
LINUXCNC_LOCK = Path("/tmp/linuxcnc.lock")
OUR_LOCK = Path("/tmp/hrsa-linuxcnc-harness.lock")
#: The interpreter for the UI script: the system one, which has the ``linuxcnc`` module.
SYSTEM_PYTHON = "/usr/bin/python3"
#: Seconds a run may take beyond the program's own time (start-up, homing, shut-down ~9 s).
OVERHEAD_S = 60.0
#: Scheduling priority of the controller's processes when run as root (lower: ahead).
NICE = -10
#: Sampler FIFO depth, samples (16 s of servo periods: halsampler may be starved meanwhile).
FIFO_DEPTH = 16384

DRIVER = r'''#!/usr/bin/python3
"""UI script for hrsa-cam's LinuxCNC harness: run one program, report as JSON."""
import json, os, sys, time
import linuxcnc

out = {"errors": [], "messages": []}
POLL_S = 0.05  # status polling period, s
STALL_S = 5.0  # no change of line, queue, state or position for this long: stalled
c, s, e = linuxcnc.command(), linuxcnc.stat(), linuxcnc.error_channel()


def drain():
    while True:
        m = e.poll()
        if not m:
            return
        kind, text = m
        if kind in (linuxcnc.NML_ERROR, linuxcnc.OPERATOR_ERROR):
            out["errors"].append(text)
        else:
            out["messages"].append(text)


def procs():
    """State and kernel wait channel of the controller's processes and threads."""
    found = {}
    for pid in os.listdir("/proc"):
        try:
            comm = open("/proc/%s/comm" % pid).read().strip()
        except OSError:
            continue
        if comm in ("milltask", "io", "rtapi_app", "linuxcncsvr", "halsampler"):
            for tid in os.listdir("/proc/%s/task" % pid):
                try:
                    st = open("/proc/%s/task/%s/stat" % (pid, tid)).read().split(")")[1].split()[0]
                    wc = open("/proc/%s/task/%s/wchan" % (pid, tid)).read().strip()
                except OSError:
                    continue
                found["%s/%s/%s" % (comm, pid, tid)] = "%s %s" % (st, wc)
    return found


def wait(pred, timeout, what):
    t0 = time.time()
    while time.time() - t0 < timeout:
        s.poll()
        drain()
        if pred():
            return True
        time.sleep(POLL_S)
    out["errors"].append("timeout waiting for " + what)
    return False


def main():
    prog, timeout = os.environ["HRSA_PROGRAM"], float(os.environ["HRSA_TIMEOUT"])
    c.state(linuxcnc.STATE_ESTOP_RESET)
    c.state(linuxcnc.STATE_ON)
    c.wait_complete()
    c.home(-1)
    c.wait_complete()
    if not wait(lambda: all(s.homed[: s.joints]), 10.0, "homing"):
        return
    c.mode(linuxcnc.MODE_AUTO)
    c.wait_complete()
    c.program_open(prog)
    s.poll()
    out["gcodes_before"] = sorted(g for g in s.gcodes if g >= 0)
    out["settings_before"] = list(s.settings)
    c.auto(linuxcnc.AUTO_RUN, 0)
    wait(lambda: s.interp_state != linuxcnc.INTERP_IDLE, 10.0, "the program to start")
    t0 = time.time()
    last, moved = None, time.time()
    while time.time() - t0 < timeout:
        s.poll()
        drain()
        if s.interp_state == linuxcnc.INTERP_IDLE and s.queue == 0:
            break
        now = (s.motion_line, s.current_line, s.queue, s.exec_state, tuple(s.position),
               round(s.delay_left, 3))
        if now != last:
            last, moved = now, time.time()
        elif time.time() - moved > STALL_S:
            out["stalled"] = True
            out["stall_procs"] = procs()
            out["errors"].append(
                "controller stalled for %.0f s at motion line %d, interpreter line %d"
                " (interp_state %d, exec_state %d, queue %d, paused %d, delay_left %.3f)"
                % (STALL_S, s.motion_line, s.current_line, s.interp_state, s.exec_state,
                   s.queue, s.paused, s.delay_left)
            )
            break
        time.sleep(POLL_S)
    else:
        out["errors"].append("timeout waiting for the program")
    out["wall_s"] = time.time() - t0
    s.poll()
    out["gcodes"] = sorted(g for g in s.gcodes if g >= 0)
    out["settings"] = list(s.settings)
    out["task_state"] = s.task_state
    out["exec_state"] = s.exec_state
    out["motion_line"] = s.motion_line
    out["current_line"] = s.current_line
    out["joints"] = s.joints
    out["interp_state"] = s.interp_state
    out["queue"] = s.queue
    time.sleep(0.5)  # let halsampler drain the FIFO
    drain()


try:
    main()
except Exception as exc:  # the harness reports it; LinuxCNC must still shut down
    out["errors"].append("driver: %r" % (exc,))
with open(os.environ["HRSA_REPORT"], "w") as fh:
    json.dump(out, fh)
'''


#: The task, run through a shell that records how it ended (a stall, so far, was always the
#: task process gone, by SIGBUS, while motion ran on).
TASK_WRAPPER = """#!/bin/sh
milltask "$@"
echo "milltask exit status $? at $(date +%s.%N)" > task-exit.txt
"""


class Busy(RuntimeError):
    """Another LinuxCNC instance holds the machine."""


@dataclass(frozen=True, eq=False)
class Run:
    """What one run produced.

    Attributes:
        period_s: the servo period. positions: ``(S, n)`` commanded axis positions at every
            servo period (axis units). line: ``(S,)`` ``motion.program-line``.
        sample_numbers: ``(S,)`` halsampler's tags; ``lost``: samples missing (gaps, overruns).
        report: the UI script's JSON (errors, final states, active G codes).
        errors: controller errors (error channel), script errors, a non-zero exit.
        log: LinuxCNC's stdout and stderr. workdir: the run's files, if kept.
        stalls: the stall messages of attempts that were repeated (see :func:`run_program`).
    """

    period_s: float
    positions: np.ndarray
    line: np.ndarray
    sample_numbers: np.ndarray
    lost: int
    report: dict
    errors: list[str]
    log: str
    workdir: Path | None = field(default=None)
    stalls: tuple[str, ...] = ()


def unavailable() -> str | None:
    """Why LinuxCNC cannot be run here, or None if it can."""
    for tool in ("linuxcnc", "halsampler", "halcmd"):
        if shutil.which(tool) is None:
            return (
                f"LinuxCNC is not installed ({tool} not on PATH; apt-get install linuxcnc-uspace)"
            )
    probe = subprocess.run(
        [SYSTEM_PYTHON, "-c", "import linuxcnc"], capture_output=True, text=True, check=False
    )
    if probe.returncode != 0:
        return f"{SYSTEM_PYTHON} has no linuxcnc module"
    if os.geteuid() == 0 and "RTAPI_UID" not in os.environ:
        try:
            pwd.getpwnam("nobody")
        except KeyError:
            return "running as root with no RTAPI_UID and no user 'nobody' for rtapi_app"
    return None


@contextlib.contextmanager
def machine_lock(wait_s: float = 120.0) -> Iterator[None]:
    """Hold our lock and wait until no LinuxCNC runs (its lock file gone); :class:`Busy` else."""
    with open(OUR_LOCK, "a") as fh:
        t0 = time.monotonic()
        while True:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() - t0 > wait_s:
                    raise Busy(f"another harness run holds {OUR_LOCK}") from None
                time.sleep(0.5)
        try:
            while LINUXCNC_LOCK.exists():
                if time.monotonic() - t0 > wait_s:
                    raise Busy(f"{LINUXCNC_LOCK} exists: another LinuxCNC is running")
                time.sleep(0.5)
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _sampler_hal(n_axes: int, samples: Path) -> str:
    letters = "xyzabcuvw"[:n_axes] if n_axes == 9 else "xyzabc"
    lines = [
        "# hrsa-cam harness: sample every joint command and the program line each servo period",
        f"loadrt sampler depth={FIFO_DEPTH} cfg={'f' * n_axes}s",
        "addf sampler.0 servo-thread",
    ]
    lines += [f"net {a}-pos => sampler.0.pin.{i}" for i, a in enumerate(letters)]
    lines += [
        f"net program-line motion.program-line => sampler.0.pin.{n_axes}",
        f"loadusr halsampler -t {samples}",
    ]
    return "\n".join(lines) + "\n"


def _env(workdir: Path) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("DISPLAY", None)  # no X: the launcher must not ask about a stale lock in a window
    # The task maps the tool table from $HOME/.tool.mmap, and every `rs274` run (the golden
    # tests) re-creates that file with O_TRUNC: the running task then dies of SIGBUS. A
    # private HOME keeps the run's own file.
    env["HOME"] = str(workdir)
    if os.geteuid() == 0 and "RTAPI_UID" not in env:
        nobody = pwd.getpwnam("nobody")
        fifo_dir = workdir / "rtapi"
        fifo_dir.mkdir(exist_ok=True)
        os.chown(fifo_dir, nobody.pw_uid, nobody.pw_gid)
        env["RTAPI_UID"] = str(nobody.pw_uid)
        env["RTAPI_FIFO_PATH"] = str(fifo_dir / "rtapi_fifo")
    return env


def _read_samples(path: Path, n_axes: int) -> tuple[np.ndarray, int]:
    """``(S, 1 + n + 1)`` rows (tag, axes, line) and the number of lost samples."""
    rows, overruns = [], 0
    if path.exists():
        for raw in path.read_text().splitlines():
            parts = raw.split()
            if parts == ["overrun"]:
                overruns += 1
                continue
            if len(parts) != n_axes + 2:
                continue  # a line cut at shut-down
            rows.append([float(p) for p in parts])
    data = np.array(rows, dtype=float).reshape(-1, n_axes + 2)
    gaps = int(np.sum(np.diff(data[:, 0]) - 1)) if len(data) > 1 else 0
    return data, gaps + overruns


def run_program(
    program: str | os.PathLike,
    robot: Robot,
    *,
    space: str,
    program_time_s: float,
    startup_code: str | None = None,
    acc_factor: float = 8.0,
    workdir: str | os.PathLike | None = None,
    wait_s: float = 120.0,
    retries: int = 0,
) -> Run:
    """Run ``program`` on the machine :class:`~hrsa_cam.linuxcnc.MachineConfig` writes for
    ``robot`` in axis space ``space`` (with its default start-up code unless
    ``startup_code``), and return what was sampled. ``program_time_s`` bounds the wait (plus
    :data:`OVERHEAD_S`). ``workdir`` keeps the run's files there (else a temporary directory).

    A run whose controller stalls (no progress for 5 s with the program unfinished) is an
    error; with ``retries`` it is repeated, the stalls kept in :attr:`Run.stalls` and the
    result the last attempt's. (Every stall seen was the task process killed by SIGBUS when
    an ``rs274`` elsewhere truncated the shared ``$HOME/.tool.mmap``; runs now get their own
    HOME.)

    Raises:
        Busy: another LinuxCNC instance (or harness run) kept the machine for ``wait_s``.
    """
    extra = {} if startup_code is None else {"startup_code": startup_code}
    config = MachineConfig.from_robot(
        robot,
        "harness",
        space,
        display="./driver.py",
        extra_halfiles=["sampler.hal"],
        acc_factor=acc_factor,
        **extra,
    )
    keep = workdir is not None
    stalls: list[str] = []
    for _ in range(1 + retries):
        work = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="hrsa-lc-"))
        work.mkdir(parents=True, exist_ok=True)
        work.chmod(0o755)  # rtapi_app (as RTAPI_UID) must reach its FIFO directory inside
        try:
            run = _run_in(Path(program), config, program_time_s, work, wait_s, keep)
        finally:
            if not keep:
                shutil.rmtree(work, ignore_errors=True)
        if not run.report.get("stalled"):
            break
        stalls += [e for e in run.errors if "stalled" in e]
    return replace(run, stalls=tuple(stalls))


def _nice() -> list[str]:
    """As root, run the controller ahead of ordinary jobs: on a loaded host the non-realtime
    task was seen starved for seconds (its status frozen, the motion queue run dry)."""
    return ["nice", "-n", str(NICE)] if os.geteuid() == 0 and shutil.which("nice") else []


def _launch(work: Path, env: dict[str, str], timeout: float) -> tuple[int, str, list[str]]:
    """``linuxcnc -r`` in its own session; on a timeout stop that session only."""
    proc = subprocess.Popen(
        [*_nice(), "linuxcnc", "-r", str(work / "hrsa.ini")],
        cwd=work,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        log, _ = proc.communicate(timeout=timeout + 30.0)
        return proc.returncode, log, []
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)  # our own process group only
        log, _ = proc.communicate(timeout=30.0)
        return proc.returncode, log, [f"linuxcnc did not finish within {timeout + 30:.0f} s"]


def _run_in(
    program: Path,
    config: MachineConfig,
    program_time_s: float,
    work: Path,
    wait_s: float,
    keep: bool,
) -> Run:
    n = len(config.space.letters)
    samples, report_path = work / "samples.txt", work / "report.json"
    (work / "sampler.hal").write_text(_sampler_hal(n, samples))
    (work / "driver.py").write_text(DRIVER)
    (work / "driver.py").chmod(0o755)
    shutil.copyfile(program, work / "program.ngc")
    (work / "task.sh").write_text(TASK_WRAPPER)
    (work / "task.sh").chmod(0o755)
    task_log = work / "task-exit.txt"
    task_log.unlink(missing_ok=True)
    config = replace(config, ini=config.ini.replace("TASK = milltask", "TASK = ./task.sh"))
    config.write(work)
    env = _env(work)
    timeout = program_time_s + OVERHEAD_S
    env.update(
        HRSA_PROGRAM=str(work / "program.ngc"),
        HRSA_TIMEOUT=str(timeout),
        HRSA_REPORT=str(report_path),
    )
    with machine_lock(wait_s):
        rc, log, errors = _launch(work, env, timeout)
    (work / "linuxcnc.log").write_text(log)
    if rc != 0:
        errors.append(f"linuxcnc exited with {rc}")
    report = json.loads(report_path.read_text()) if report_path.exists() else {}
    if not report:
        errors.append("the UI script wrote no report")
    errors += report.get("errors", [])
    if task_log.exists() and report.get("stalled"):
        errors.append(f"the task process ended early: {task_log.read_text().strip()}")
    data, lost = _read_samples(samples, n)
    return Run(
        period_s=SERVO_PERIOD_NS * 1e-9,
        positions=data[:, 1 : 1 + n],
        line=data[:, 1 + n].astype(int),
        sample_numbers=data[:, 0].astype(int),
        lost=lost,
        report=report,
        errors=errors,
        log=log,
        workdir=work if keep else None,
    )


# --------------------------------------------------------------------------- the program side
#
# Its own reader of what the checks need (header keys, blocks, target comments), so that the
# execution checks do not lean on hrsa_cam.program, whose format is about to change.

_RE_HEAD = re.compile(r"^\(hrsa ([a-z0-9_.]+) = ([^()]*)\)$")
_RE_WORD = re.compile(r"([XYZABCUVWFP])(-?\d+(?:\.\d+)?)")
_RE_TARGET = re.compile(r"\(([^()]*)\)\s*$")


@dataclass(frozen=True, eq=False)
class ProgramBlocks:
    """What the execution checks read from a program (``M`` blocks).

    Attributes:
        header: ``key -> value``. letters: the axis letters, in the header's ``axes`` order.
        quantities: what each letter carries (``qd1``, ``u1``, ``s1_t1``...).
        line: ``(M,)`` 1-based file lines. code: ``(M,)`` 0, 1 or 4. words: ``(M, n)`` axis
            values (a dwell repeats the block before). duration: ``(M,)`` s (0 for the G0).
        kind: ``(M,)`` letters. op, point: ``(M,)``. target: ``(M, 3)`` mm. axis: ``(M, 3)``.
        axis_tol: ``(M,)`` rad. standoff: ``(M, 2)`` mm (NaN off stations).
    """

    header: dict[str, str]
    letters: tuple[str, ...]
    quantities: tuple[str, ...]
    line: np.ndarray
    code: np.ndarray
    words: np.ndarray
    duration: np.ndarray
    kind: np.ndarray
    op: np.ndarray
    point: np.ndarray
    target: np.ndarray
    axis: np.ndarray
    axis_tol: np.ndarray
    standoff: np.ndarray

    def floats(self, key: str) -> np.ndarray:
        return np.array([float(x) for x in self.header[key].split()])

    def matrix(self, key: str) -> np.ndarray:
        return np.array([self.floats(f"{key}.row{r}") for r in range(4)])

    @property
    def space(self) -> str:
        """The axis space the header declares (``joints``, ``bending`` or ``tendons``)."""
        q = self.quantities
        if q[0] == "qd1":
            return "joints"
        if q[0] == "u1":
            return "bending"
        if len(q) == 9:
            return "tendons"
        raise ValueError(f"unknown axes {self.header.get('axes')!r}")

    def robot(self) -> Robot:
        """The robot the header records (geometry and limits)."""
        lo, hi = self.floats("robot.joint_lo_rad"), self.floats("robot.joint_hi_rad")
        return Robot(
            lengths=self.floats("robot.lengths_mm"),
            joint_limits=np.stack([lo, hi], axis=1),
            base=self.matrix("robot.base"),
            tool=self.matrix("robot.tool"),
            body_radius=self.floats("robot.body_radius_mm"),
            vel_limit=self.floats("robot.vel_limit_rad_s"),
            acc_limit=self.floats("robot.acc_limit_rad_s2"),
            jerk_limit=self.floats("robot.jerk_limit_rad_s3"),
        )

    @property
    def cycle_time_s(self) -> float:
        return float(self.header["cycle_time_s"])

    def position_tol(self) -> np.ndarray:
        """``(M,)`` each block's operation position tolerance, mm."""
        tol = {}
        for key, value in self.header.items():
            if key.startswith("operation."):
                fields = dict(f.split("=", 1) for f in value.split())
                tol[int(key.split(".")[1])] = float(fields["position_mm"])
        return np.array([tol[int(o)] for o in self.op])


def _target_fields(comment: str) -> dict[str, str]:
    return dict(f.split("=", 1) for f in comment.split())


def read_blocks(text: str) -> ProgramBlocks:
    """Parse ``text`` (an hrsa program) into :class:`ProgramBlocks`."""
    header: dict[str, str] = {}
    rows: list[dict] = []
    for no, raw in enumerate(text.split("\n"), start=1):
        m = _RE_HEAD.match(raw)
        if m:
            header[m.group(1)] = m.group(2).strip()
            continue
        if not raw.startswith("N"):
            continue
        code_part, comment = raw.split("(", 1)
        code = int(code_part.split()[1][1:])
        words = dict(_RE_WORD.findall(code_part.split(None, 2)[2] if code != 4 else ""))
        p_word = _RE_WORD.findall(code_part)
        rows.append(
            dict(line=no, code=code, words=words, p=p_word, t=_target_fields(comment.rstrip(")")))
        )
    pairs = [a.split("=") for a in header["axes"].split()]
    letters = tuple(p[0] for p in pairs)
    quantities = tuple(p[1] for p in pairs)
    return _assemble(header, letters, quantities, rows)


def _assemble(header, letters, quantities, rows) -> ProgramBlocks:
    m, n = len(rows), len(letters)
    words, duration = np.zeros((m, n)), np.zeros(m)
    for j, r in enumerate(rows):
        if r["code"] == 4:
            words[j] = words[j - 1]
            duration[j] = float(dict(r["p"])["P"])
        else:
            words[j] = [float(r["words"][a]) for a in letters]
            duration[j] = 60.0 / float(r["words"]["F"]) if r["code"] == 1 else 0.0
    t = [r["t"] for r in rows]
    vec = lambda key: np.array([[float(x) for x in f[key].split(",")] for f in t])  # noqa: E731
    return ProgramBlocks(
        header=header,
        letters=letters,
        quantities=quantities,
        line=np.array([r["line"] for r in rows]),
        code=np.array([r["code"] for r in rows]),
        words=words,
        duration=duration,
        kind=np.array([f["k"] for f in t]),
        op=np.array([int(f["o"]) for f in t]),
        point=np.array([int(f["i"]) for f in t]),
        target=vec("p"),
        axis=vec("a"),
        axis_tol=np.radians([float(f["ta"]) for f in t]),
        standoff=np.array(
            [[float(x) for x in f["sr"].split(",")] if "sr" in f else [np.nan] * 2 for f in t]
        ),
    )


# --------------------------------------------------------------------------- the checks

#: Rounding allowance added to every position tolerance, mm (as ``hrsa verify``).
ROUND_MM = 1e-4
#: ... and to every angle, rad.
ROUND_RAD = 5e-7
#: Kinds of blocks whose target is a tool-path point's tip (not a station's aim point).
TIP_POINT_KINDS = frozenset("CARL")
STATION_KINDS = frozenset("SD")


@dataclass(frozen=True)
class Execution:
    """Figures of one executed program, from the samples through our FK.

    Attributes:
        blocks: blocks in the program. executed: motion blocks whose line the controller
            reached (every G0/G1 should be). missing: their N numbers.
        duration_s: executed time from the start of the first timed block to the end of the
            last (servo periods counted). cycle_time_s: the header's.
        chord_dev_mm: largest distance of the executed tip from the chord between the targets
            of the blocks it runs between (``chords`` array per sample is not kept).
        target_miss_mm: largest distance of a tool-path point's target (kinds C A R L) from
            the executed tip's path, beyond nothing (compare with ``target_tol_mm``).
        target_excess_mm: largest miss minus that point's tolerance (<= 0: all passed); the
            start pose (the G0's end) is judged by :func:`_start_excess`.
        cut_targets: tool-path points checked. station_excess_rad / _mm: stations' aim angle
            and standoff beyond their allowance (<= 0: all met; NaN if none).
        path_mm: the header's path tolerance. errors: controller and harness errors.
    """

    blocks: int
    executed: int
    missing: tuple[int, ...]
    duration_s: float
    cycle_time_s: float
    chord_dev_mm: float
    target_miss_mm: float
    target_excess_mm: float
    cut_targets: int
    station_excess_rad: float
    station_excess_mm: float
    path_mm: float
    errors: tuple[str, ...]

    @property
    def time_error(self) -> float:
        """``duration_s / cycle_time_s - 1``."""
        return self.duration_s / self.cycle_time_s - 1.0


def tool_poses(prog: ProgramBlocks, values: np.ndarray) -> np.ndarray:
    """Axis values ``(..., n)`` in the header's space -> tool poses ``(..., 4, 4)``, part
    coordinates, by :func:`hrsa_cam.kinematics.forward_bending`."""
    from hrsa_cam import kinematics as kin
    from hrsa_cam.linuxcnc import AxisSpace

    w = AxisSpace.from_robot(Robot(), prog.space).to_bending(values)
    lengths = prog.floats("robot.lengths_mm")
    return prog.matrix("robot.base") @ kin.forward_bending(w, lengths) @ prog.matrix("robot.tool")


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points ``(S, 3)`` from segments ``a -> b`` ``(S, 3)``."""
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    t = np.where(dd > 0, np.einsum("ij,ij->i", p - a, d) / np.where(dd > 0, dd, 1.0), 0.0)
    return np.linalg.norm(p - (a + np.clip(t, 0.0, 1.0)[:, None] * d), axis=1)


def _point_to_polyline(x: np.ndarray, pts: np.ndarray) -> float:
    """Distance of a point ``(3,)`` from the polyline through ``pts`` ``(K, 3)``."""
    if len(pts) == 1:
        return float(np.linalg.norm(pts[0] - x))
    a, b = pts[:-1], pts[1:]
    return float(_seg_dist(np.broadcast_to(x, a.shape), a, b).min())


def _vertices(prog: ProgramBlocks, block_tips: np.ndarray) -> np.ndarray:
    """The chord polyline's vertices: targets, or the block's own tip at stations."""
    station = np.isin(prog.kind, list(STATION_KINDS))
    return np.where(station[:, None], block_tips, prog.target)


def analyse(run: Run, prog: ProgramBlocks) -> Execution:
    """The execution figures of ``run`` of ``prog``."""
    m = len(prog.line)
    block = _block_of_samples(run, prog)
    seen = set(block[block >= 0].tolist())
    motion = [j for j in range(m) if prog.code[j] in (0, 1)]
    missing = tuple(j + 1 for j in motion if j not in seen)
    errors = list(run.errors)
    if run.lost:
        errors.append(f"{run.lost} samples lost")
    timed = np.flatnonzero(block >= 1)
    if len(timed) == 0 or not np.any(block == 0):
        errors.append("no timed block was executed")
        return _failed(prog, len(seen), missing, errors)
    start = int(np.flatnonzero(block == 0)[-1]) + 1  # the G0 is done
    end = int(timed[-1]) + 1
    trailing = float(prog.duration[int(block[timed[-1]]) + 1 :].sum())  # final dwells, as timed
    tips = tool_poses(prog, run.positions)[:, :3, 3]
    verts = _vertices(prog, tool_poses(prog, prog.words)[:, :3, 3])
    # The G0 is no part of the timed path: the chords start where the arm is nearest the start
    # pose (program-line leads the samples by ~2 servo periods).
    near = slice(max(start - 5, 0), start + 10)
    arrival = near.start + int(np.argmin(np.abs(run.positions[near] - prog.words[0]).max(axis=1)))
    chord = _chord_deviation(tips, block, verts, arrival, end)
    miss, excess, n_pts = _target_misses(prog, tips, block, verts)
    if prog.kind[0] in TIP_POINT_KINDS:
        excess = max(excess, _start_excess(prog, tips, block))
    st_rad, st_mm = _station_excess(prog, run, block)
    return Execution(
        blocks=m,
        executed=len(seen),
        missing=missing,
        duration_s=(end - start) * run.period_s + trailing,
        cycle_time_s=float(prog.header["cycle_time_s"]),
        chord_dev_mm=chord,
        target_miss_mm=miss,
        target_excess_mm=excess,
        cut_targets=n_pts,
        station_excess_rad=st_rad,
        station_excess_mm=st_mm,
        path_mm=float(prog.header["tolerance.path_mm"]),
        errors=tuple(errors),
    )


def _failed(prog: ProgramBlocks, executed: int, missing, errors) -> Execution:
    nan = float("nan")
    return Execution(
        len(prog.line),
        executed,
        missing,
        nan,
        prog.cycle_time_s,
        nan,
        nan,
        nan,
        0,
        nan,
        nan,
        float(prog.header["tolerance.path_mm"]),
        tuple(errors),
    )


def _chord_deviation(tips, block, verts, start: int, end: int) -> float:
    """Largest distance of each sample's tip from the nearest of the chords of its block and
    the blocks on either side (``motion.program-line`` leads the samples by ~2 servo periods,
    and a blend spans two chords)."""
    m = len(verts)
    s = np.arange(start, min(end + 5, len(tips)))
    j = np.maximum.accumulate(np.where(block[s] >= 1, block[s], 1))  # after the end: the last
    best = np.full(len(s), np.inf)
    for k in (j - 1, j, j + 1):
        k = np.clip(k, 1, m - 1)
        best = np.minimum(best, _seg_dist(tips[s], verts[k - 1], verts[k]))
    return float(best.max())


def _windows(block: np.ndarray, j: int, pad: int = 5) -> slice:
    """Samples around the end of block ``j``: from its first sample to the first of ``j+1``."""
    idx = np.flatnonzero(block == j)
    nxt = np.flatnonzero(block > j)
    if len(idx) == 0:
        return slice(0, 0)
    stop = int(nxt[0]) + pad if len(nxt) else len(block)
    return slice(max(int(idx[0]) - pad, 0), stop)


def _junction(block: np.ndarray, j: int, pad: int = 5) -> slice:
    """Samples of blocks ``j`` and ``j + 1`` (padded): where the tip passes block ``j``'s
    target. Both blocks, not only up to where ``motion.program-line`` turns to ``j + 1``: that
    line leads the samples (~2 servo periods, and inside a blend it names the faster block), so
    at speed the target is passed several samples after the line has turned (fig. 50 mm/s: 4.5
    samples, 0.2 mm of tip travel)."""
    idx = np.flatnonzero(block == j)
    if len(idx) == 0:
        return slice(0, 0)
    nxt = np.flatnonzero(block == j + 1)
    stop = int(nxt[-1]) + pad + 1 if len(nxt) else len(block)
    return slice(max(int(idx[0]) - pad, 0), min(stop, len(block)))


def _target_distances(prog, tips, block, verts) -> np.ndarray:
    """``(M,)`` distance of each tool-path target (kinds C A R L, after the first block) from
    the executed tip's path: the polyline through the samples of the two blocks that meet
    there. NaN for other blocks and for a block never executed."""
    out = np.full(len(prog.line), np.nan)
    for j in np.flatnonzero(np.isin(prog.kind, list(TIP_POINT_KINDS))):
        win = _junction(block, int(j))
        if j == 0 or win.stop <= win.start:  # the G0's end: see _start_excess
            continue
        out[j] = _point_to_polyline(verts[j], tips[win])
    return out


def target_distances(run: Run, prog: ProgramBlocks) -> np.ndarray:
    """``(M,)`` each tool-path target's distance from the executed path, mm (NaN off them)."""
    tips = tool_poses(prog, run.positions)[:, :3, 3]
    verts = _vertices(prog, tool_poses(prog, prog.words)[:, :3, 3])
    return _target_distances(prog, tips, _block_of_samples(run, prog), verts)


def _block_of_samples(run: Run, prog: ProgramBlocks) -> np.ndarray:
    """``(S,)`` the block index of each sample's ``motion.program-line`` (-1: none)."""
    index_of = {int(line): j for j, line in enumerate(prog.line)}
    return np.array([index_of.get(int(x), -1) for x in run.line])


def _target_misses(prog, tips, block, verts) -> tuple[float, float, int]:
    """Largest distance of a tool-path target from the executed path, that minus its
    tolerance, and the number of targets."""
    d = _target_distances(prog, tips, block, verts)
    seen = ~np.isnan(d)
    if not seen.any():
        return 0.0, float("-inf"), 0
    tol = prog.position_tol() + ROUND_MM
    return float(d[seen].max()), float((d - tol)[seen].max()), int(seen.sum())


def _start_excess(prog, tips, block) -> float:
    """How far the G0 stops short of the start pose, beyond its tolerance (<= 0: reached).

    The G0 is the controller's own move and meets the first timed block at a corner; the
    commanded positions are samples, one per servo period, so the nearest sample may lie up
    to one servo period's travel from the corner. That travel is allowed here.
    """
    tol = prog.position_tol()[0] + ROUND_MM
    near = slice(max(int(np.flatnonzero(block == 0)[-1]) - 5, 0), int(np.argmax(block >= 1)) + 5)
    d = np.linalg.norm(tips[near] - prog.target[0], axis=1)
    step = np.linalg.norm(np.diff(tips[near], axis=0), axis=1)
    step = np.maximum(np.r_[step, 0.0], np.r_[0.0, step])  # the longer step at each sample
    return float((d - step).min() - tol)


def _station_excess(prog, run: Run, block) -> tuple[float, float]:
    """Aim angle and standoff beyond their allowance at each station (kinds S, D), at the
    sample where its block ends (the arm is at rest there)."""
    idx = np.flatnonzero(np.isin(prog.kind, list(STATION_KINDS)))
    if len(idx) == 0:
        return float("nan"), float("nan")
    ang, dist = -np.inf, -np.inf
    for j in idx:
        win = _windows(block, int(j), pad=0)
        if win.stop <= win.start:
            continue
        T = tool_poses(prog, run.positions[win.stop - 1])
        los = prog.target[j] - T[:3, 3]
        z = T[:3, 2]
        along = float(los @ z)
        cosang = along / max(float(np.linalg.norm(los)), 1e-12)
        ang = max(ang, float(np.arccos(np.clip(cosang, -1, 1))) - prog.axis_tol[j] - ROUND_RAD)
        lo, hi = prog.standoff[j]
        dist = max(dist, max(lo - along, along - hi) - ROUND_MM)
    return float(ang), float(dist)


# --------------------------------------------------------------------------- a preview

_RE_MOVE = re.compile(r"(N\d+ G[01]) X(\S+) Y(\S+) Z(\S+) A(\S+) B(\S+) C(\S+)( .*)")


def rewrite_words(text: str, space: str) -> str:
    """A format-1 program (``qd/qb`` words) with the same blocks in axis space ``space``:
    ``bending`` (``u1..v3``, deg) or ``tendons`` (nine tendons, mm, default layout). Only the
    ``axes`` header and the words change (the checksum is not renewed): a preview, for the
    harness, of the words issue 10 item 1 makes the writer emit."""
    from hrsa_cam import kinematics as kin
    from hrsa_cam.linuxcnc import AxisSpace

    ax = AxisSpace.from_robot(Robot(), space)
    axes = " ".join(f"{a}={q}" for a, q in zip(ax.letters, ax.quantities, strict=True))
    out = []
    for line in text.split("\n"):
        if line.startswith("(hrsa axes = "):
            line = f"(hrsa axes = {axes})"
        m = _RE_MOVE.match(line)
        if m:
            q = np.radians([float(m.group(i)) for i in range(2, 8)])
            values = ax.from_bending(kin.to_bending_vector(q))
            words = " ".join(f"{a}{v:.6f}" for a, v in zip(ax.letters, values, strict=True))
            line = f"{m.group(1)} {words}{m.group(8)}"
        out.append(line)
    return "\n".join(out)
