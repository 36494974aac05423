"""Files: output that appears whole or not at all, alone (:func:`atomic_open`) or as a set
(:func:`write_file_set`, with :func:`manifest_problems` to tell a mixed or stale set), and input
read with a size cap that never blocks on a FIFO or a device (:func:`read_limited`)."""

from __future__ import annotations

import contextlib
import glob
import hashlib
import json
import os
import shutil
import stat
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import IO, Any

from .exceptions import InputError


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w", **kwargs: Any) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; rename it over ``path`` only if the block succeeds.

    A crash or an exception inside the block leaves ``path`` as it was (absent or old).
    Text mode uses ``newline="\\n"`` so that output is byte-identical across platforms.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    # mkstemp makes the file 0600; an output file gets the usual permissions from the umask.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    if "b" not in mode:
        kwargs.setdefault("newline", "\n")
        kwargs.setdefault("encoding", "utf-8")
    try:
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` atomically (UTF-8, LF line ends)."""
    with atomic_open(path, "w") as fh:
        fh.write(text)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)


#: Size caps of the files hrsa-cam reads whole, bytes. A job file is text a person writes
#: (the largest example is 3 kB; the schema's 100,000 explicit spots are about 4 MB, which the
#: YAML parser reads in about 20 s); a mesh of five million triangles is about 250 MB of binary
#: STL; a program of a million blocks is about 200 MB (it is read streamed, never whole: the
#: cap bounds the time, about five million blocks).
MAX_JOB_BYTES: int = 4 * 2**20
MAX_MESH_BYTES: int = 256 * 2**20
MAX_PROGRAM_BYTES: int = 1024 * 2**20


def open_limited(path: str | os.PathLike[str], max_bytes: int, what: str) -> IO[bytes]:
    """A regular file of at most ``max_bytes``, opened for reading (binary) without blocking on
    what is no file (a FIFO, ``/dev/zero``, a terminal). The caller closes it; a reader that
    streams it checks that it does not grow past ``max_bytes`` while read.

    ``what`` names the file in messages ("job file", "mesh file", "program").

    Raises:
        InputError: the file is missing, is no regular file, is larger than ``max_bytes``, or
            cannot be opened; the message names the path and ``what``.
    """
    where = short_path(path)
    try:
        # O_NONBLOCK: opening a FIFO for reading would otherwise wait for a writer.
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise InputError(f"no such {what}", where=where) from None
    except OSError as exc:
        raise InputError(f"cannot read the {what} ({exc.strerror})", where=where) from None
    fh = os.fdopen(fd, "rb")
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"the {what} is not a regular file", where=where)
        if st.st_size > max_bytes:
            raise InputError(
                f"the {what} is {st.st_size} bytes, more than the cap of {max_bytes}", where=where
            )
    except BaseException:
        fh.close()
        raise
    return fh


def read_limited(path: str | os.PathLike[str], max_bytes: int, what: str) -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` (see :func:`open_limited`).

    Raises:
        InputError: the file is missing, is no regular file, is larger than ``max_bytes``, or
            cannot be read; the message names the path and ``what``.
    """
    where = short_path(path)
    with open_limited(path, max_bytes, what) as fh:
        try:
            data = fh.read(max_bytes + 1)
        except OSError as exc:
            raise InputError(f"cannot read the {what} ({exc.strerror})", where=where) from None
    if len(data) > max_bytes:  # grew while being read
        raise InputError(f"the {what} is larger than the cap of {max_bytes} bytes", where=where)
    return data


def short_path(path: str | os.PathLike[str], limit: int = 120) -> str:
    """A path as a message quotes it: cut in the middle beyond ``limit`` characters (a
    5,000-character name is no message)."""
    text = os.fspath(path)
    text = text if isinstance(text, str) else text.decode(errors="replace")
    return text if len(text) <= limit else f"{text[: limit // 2]}...{text[-limit // 2 :]}"


# --------------------------------------------------------------------------- output sets

#: The file in a staging folder that says every file of the set is written and names them.
_JOURNAL = "journal.json"
#: Suffix a retired file gets: the latest plan does not stand behind it.
STALE_SUFFIX = ".stale"


def output_folder(folder: str | os.PathLike[str], label: str | None = None) -> Path:
    """``folder``, created if need be. ``label`` names it in messages (``-o out/``).

    Raises:
        InputError: it cannot be created, or is no folder.
    """
    out = Path(folder)
    where = label or short_path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise InputError(
            "cannot create the output folder: a file is in the way", where=where
        ) from None
    except OSError as exc:
        raise InputError(
            f"cannot create the output folder: {exc.strerror or type(exc).__name__}", where=where
        ) from None
    return out


#: What a file of a set is made of: its bytes; its pieces, written as they come (a streamed
#: export is never held whole); or a function of the SHA-256 (hex) of the files written before
#: it in the set, ``name -> hex`` (a summary that carries their manifest, written last).
FileData = bytes | Iterable[bytes] | Callable[[dict[str, str]], bytes]


def write_file_set(
    folder: str | os.PathLike[str],
    files: dict[str, FileData],
    *,
    tag: str,
    retire: tuple[str, ...] = (),
    label: str | None = None,
) -> list[Path]:
    """Write ``files`` (name -> :data:`FileData`) into ``folder`` as one set: old or new as a
    whole.

    Every file is first written (and fsynced) into the hidden staging folder
    ``folder/.<tag>.staging``, in ``files``' order, then a journal naming them; only then are
    the files renamed into place, in the same order (put the file that vouches for the others
    last), after renaming each name of ``retire`` that exists to ``<name>.stale``. A run killed
    before the journal leaves the old set and a staging folder that the next run removes (an
    exception while staging removes it at once); one killed while renaming leaves a journal with
    which the next run (:func:`recover_file_set`) finishes the renames. Also removes
    ``.<name>.*.tmp`` leftovers of :func:`atomic_open`.

    Returns the paths written. Raises :class:`InputError` naming ``label`` (or the folder).
    """
    out = output_folder(folder, label)
    where = label or short_path(out)
    try:
        recover_file_set(out, tag, (*files, *retire))
        stage = out / f".{tag}.staging"
        stage.mkdir()
        try:
            digests: dict[str, str] = {}
            for name, data in files.items():
                made = data(dict(digests)) if callable(data) else data
                digests[name] = _write_synced(stage / name, made)
        except BaseException:
            shutil.rmtree(stage, ignore_errors=True)
            raise
        journal = {"files": list(files), "retire": list(retire)}
        _write_synced(stage / _JOURNAL, json.dumps(journal).encode())
        _fsync_dir(stage)
        _commit(out, stage, journal)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise InputError(f"cannot write the output files: {reason}", where=where) from None
    return [out / name for name in files]


def recover_file_set(
    folder: str | os.PathLike[str], tag: str, names: tuple[str, ...] = ()
) -> str | None:
    """Finish or undo an interrupted :func:`write_file_set` of ``tag`` in ``folder``, and remove
    the ``.<name>.*.tmp`` leftovers of the given names. Returns ``"finished"`` (the journal
    was complete: the new set is now in place), ``"undone"`` (the old set stays) or None."""
    out = Path(folder)
    stage = out / f".{tag}.staging"
    done = None
    if stage.is_dir():
        try:
            journal = json.loads((stage / _JOURNAL).read_text())
        except (OSError, ValueError):
            journal = None
        if journal is not None:
            _commit(out, stage, journal)
            done = "finished"
        else:
            shutil.rmtree(stage)
            done = "undone"
    for name in names:
        for tmp in out.glob(f".{glob.escape(name)}.*.tmp"):
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
    return done


def _commit(out: Path, stage: Path, journal: dict[str, list[str]]) -> None:
    """Rename a written set into place (idempotent: a rerun after a kill goes on)."""
    for name in journal["retire"]:
        if (out / name).exists():
            os.replace(out / name, out / (name + STALE_SUFFIX))
    for name in journal["files"]:
        if (stage / name).exists():
            os.replace(stage / name, out / name)
        with contextlib.suppress(FileNotFoundError):
            (out / (name + STALE_SUFFIX)).unlink()
    _fsync_dir(out)
    shutil.rmtree(stage)


def _write_synced(path: Path, data: bytes | Iterable[bytes]) -> str:
    """Write ``data`` (bytes, or pieces of them) to ``path`` and fsync it; returns the SHA-256
    (hex) of what was written."""
    digest = hashlib.sha256()
    with open(path, "wb") as fh:
        for piece in (data,) if isinstance(data, bytes) else data:
            digest.update(piece)
            fh.write(piece)
        fh.flush()
        os.fsync(fh.fileno())
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)
    return digest.hexdigest()


def _fsync_dir(path: Path) -> None:
    """Make renames in ``path`` durable (where the platform can open a folder)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def sha256_file(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of a file's bytes, read in chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def manifest_problems(folder: str | os.PathLike[str], manifest: dict[str, str | None]) -> list[str]:
    """What in ``folder`` disagrees with a manifest (name -> SHA-256 hex, or None for a file
    that must be absent): one message per file, empty if the set is whole."""
    out = Path(folder)
    problems = []
    for name, sha in sorted(manifest.items()):
        path = out / name
        if sha is None:
            if path.exists():
                problems.append(f"{name}: present, but the latest plan wrote none (stale)")
        elif not path.is_file():
            problems.append(f"{name}: missing from the set")
        elif sha256_file(path) != sha:
            problems.append(f"{name}: not the file the latest plan wrote (SHA-256 differs)")
    return problems


#: The key of the manifest in a summary JSON that :func:`hrsa_cam.pipeline.write_outputs`
#: writes beside a program (``<job>.summary.json`` beside ``<job>.ngc``).
MANIFEST_KEY = "outputs"


def program_set_problems(program: str | os.PathLike[str]) -> list[str]:
    """Whether the plan whose summary sits beside ``program`` stands behind it.

    Reads ``<stem>.summary.json`` in the program's folder; if it holds a manifest
    (:data:`MANIFEST_KEY`), returns :func:`manifest_problems` for the program's own entry (a
    stale program: the latest plan wrote none, or another one). Returns ``[]`` when there is no
    summary or no manifest (a program copied alone is judged by its contents only).
    """
    path = Path(program)
    summary = path.with_name(f"{path.stem}.summary.json")
    try:
        manifest = json.loads(read_limited(summary, MAX_PROGRAM_BYTES, "summary")).get(MANIFEST_KEY)
    except (InputError, ValueError, AttributeError):
        return []
    if not isinstance(manifest, dict) or path.name not in manifest:
        return []
    return manifest_problems(path.parent, {path.name: manifest[path.name]})
