"""The one guarded output path: check an output, write it to a temporary sibling, then rename.

Every command that writes ``--out`` goes through :func:`check_output` (the CLI runs it before
any work, from the command's :class:`OutputSpec`) and writes through :func:`atomic_output`
(or :func:`replace_file` for files rewritten in place). The rules, each a one-line
:class:`~ndp_il.core.errors.NdpError`:

- an existing output (other than an empty folder) is refused unless ``overwrite``;
  ``overwrite`` never replaces a folder with a file or a file with a folder;
- an output is never, contains, or sits inside one of the command's inputs, and never sits
  inside an existing LeRobot dataset or ndp-il checkpoint (it would corrupt it);
- the path must be writable: a read-only file system, a missing permission, a parent that is
  a file, or a name or path too long for the file system are stated before work starts;
- ``overwrite`` never deletes what ndp-il did not write: an existing folder is replaced only
  when it is a LeRobot dataset, an ndp-il checkpoint, an expert folder, or a folder this
  module wrote (its :data:`MANIFEST` lists every file, and nothing else is in it). A folder
  the user owns (a video folder with other files in it, say) is refused in one line.

Temporary folders are named ``.<name>.ndp-<pid>-<random>.tmp`` beside the output and hold an
``owner.json``. They are removed when the write fails; one left by a process that was killed
(its pid is gone), or by an earlier failed write of this process that a late writer recreated
after its removal (no ``owner.json`` then: the pid is read from the name), is removed by the
next write of the same output, which first puts back a previous output the killed process had
moved aside.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import hashlib
import json
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ndp_il.core.errors import NdpError, param

FILE, FOLDER = "file", "folder"
TMP_MARK = ".ndp-"
OWNER_FILE = "owner.json"
OLD_NAME = "previous"
MANIFEST = ".ndp-il-output.json"
"""Written into every plain folder output: the files ndp-il wrote (what ``overwrite`` may
delete)."""
_ACTIVE: set[Path] = set()  # this process's temporary folders in use
_TMP_PREFIX_CHARS = 64  # of the output's name in its temporary folder's name
NO_SPACE = os.strerror(errno.ENOSPC)


class OutputWriteError(NdpError):
    """Writing an output failed (a full disk, say); ``reason`` is the short cause."""

    def __init__(self, message: str, reason: str):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class OutputSpec:
    """How a command's ``--out`` is guarded (declared once per command, checked by the CLI).

    Attributes:
        kind: ``"file"`` or ``"folder"`` (of ``--out``).
        inputs: names of the argparse destinations that hold the command's input paths.
        resume: name of the flag that continues an existing output in place (``"resume"``).
        default: the ``--out`` used when none is given; ``{name}`` fields are filled from
            the parsed arguments (``"checkpoints/{model}"``), ``{name_name}`` with the last
            part of a path argument; None: no output by default.
    """

    kind: str
    inputs: tuple[str, ...] = ()
    resume: str | None = None
    default: str | None = None
    others: tuple[tuple[str, str], ...] = ()
    """Further outputs of the command: ``(argparse destination, kind)``, guarded like
    ``--out`` (``("video", "folder")`` for ``eval --video DIR``)."""


def _exists(path: Path) -> bool:
    try:
        return path.exists() or path.is_symlink()
    except OSError:  # e.g. a name too long for the file system
        return False


def _is_empty_folder(path: Path) -> bool:
    return path.is_dir() and not path.is_symlink() and not any(path.iterdir())


def _existing_ancestor(path: Path) -> Path:
    for parent in path.parents:
        if _exists(parent):
            return parent
    return Path(path.anchor or ".")


def _limit(path: Path, name: str, fallback: int) -> int:
    try:
        return int(os.pathconf(path, name))
    except (OSError, ValueError):
        return fallback


def is_dataset_or_checkpoint(folder: Path) -> str | None:
    """``"LeRobot dataset"``, ``"ndp-il checkpoint"``, or None for any other folder."""
    if (folder / "meta" / "info.json").is_file():
        return "LeRobot dataset"
    if (folder / "config.json").is_file() and (folder / "model.safetensors").is_file():
        return "ndp-il checkpoint"
    return None


def _files_under(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                  if not p.is_dir() or p.is_symlink())


def _replaced_whole(folder: Path) -> bool:
    """A dataset, a checkpoint or an expert folder: ``overwrite`` replaces it as a whole."""
    return bool(is_dataset_or_checkpoint(folder)) or (folder / "card.json").is_file()


def write_manifest(folder: Path) -> None:
    """Record the files of a plain folder output (not a dataset or checkpoint) in it."""
    if _replaced_whole(folder):
        return
    files = [f for f in _files_under(folder) if f != MANIFEST]
    (folder / MANIFEST).write_text(json.dumps({"written_by": "ndp-il", "files": files},
                                              indent=1) + "\n")


def _read_manifest(folder: Path) -> tuple[set[str], set[str]]:
    """``(files, folders)`` the :data:`MANIFEST` of ``folder`` lists (empty when it has none)."""
    try:
        manifest = json.loads((folder / MANIFEST).read_text())
        files = {str(f) for f in manifest["files"]}
        folders = {str(f) for f in manifest.get("folders", [])}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return set(), set()
    return files, folders


def record_written(folder: str | os.PathLike, *, files: Iterable[str] = (),
                   folders: Iterable[str] = ()) -> None:
    """Add to ``folder``'s :data:`MANIFEST` what ndp-il writes into it in place.

    For a folder output that is built where it stands rather than swapped in (a DAgger run
    folder: its dataset, round checkpoints and record appear one step at a time), so that
    ``overwrite`` recognises it as ndp-il's. ``files`` are paths relative to ``folder``;
    ``folders`` are subfolders whose whole content ndp-il writes (a dataset, a checkpoint).
    Names not written yet may be listed: only files present are ever compared. The manifest
    is replaced atomically.
    """
    root = Path(folder)
    listed, whole = _read_manifest(root)
    listed.update(str(f) for f in files)
    whole.update(str(f) for f in folders)
    replace_text(root / MANIFEST, json.dumps({"written_by": "ndp-il", "files": sorted(listed),
                                              "folders": sorted(whole)}, indent=1) + "\n")


def _is_temporary_name(name: str) -> bool:
    """Whether ``name`` is one of this module's temporaries (``.NAME.ndp-PID-X.tmp``)."""
    return re.fullmatch(r"\..+\.ndp-\d+-[^/]+\.tmp", name) is not None


def foreign_files(folder: Path) -> list[str]:
    """Files in an existing folder output that ndp-il did not write (empty: replaceable).

    Datasets, checkpoints and expert folders are replaced whole; any other folder only when
    its :data:`MANIFEST` accounts for every file in it: a file it lists, a file under a
    subfolder it lists as written whole (:func:`record_written`), or a file of a temporary
    this module left beside an inner output (a killed write's, removed by the next one).
    """
    if _replaced_whole(folder):
        return []
    present = [f for f in _files_under(folder) if f != MANIFEST]
    listed, whole = _read_manifest(folder)
    if not listed and not whole:
        return present
    return [f for f in present if f not in listed and not _is_temporary_name(Path(f).parts[0])
            and not any(f.startswith(f"{inner}/") for inner in whole)]


def describe_write_failure(err: BaseException, path: str | os.PathLike | None = None) -> str:
    """A short cause for a failed write: the system's words for its errno, else its text.

    The errno comes from an ``OSError``, or from the message of errors that only print it
    (pyarrow's ``[errno 28] ...``). Without one, "No space left on device" when the file
    system of ``path`` is full (torch and safetensors wrap ENOSPC in errors of their own).
    """
    code = err.errno if isinstance(err, OSError) else None
    if not isinstance(code, int):
        found = re.search(r"\[errno (\d+)\]", str(err), flags=re.IGNORECASE)
        code = int(found.group(1)) if found else None
    if code:
        return os.strerror(code)
    if path is not None:
        try:
            if shutil.disk_usage(_existing_ancestor(Path(os.path.abspath(path)))).free < 1 << 20:
                return NO_SPACE
        except OSError:
            pass
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0][:200]}" if text else type(err).__name__


def check_output(path: str | os.PathLike, *, overwrite: bool = False, kind: str | None = None,
                 inputs: Iterable[str | os.PathLike | None] = (), resume: bool = False,
                 option_name: str = "out") -> Path:
    """Check that ``path`` may be written; return it as a Path.

    Args:
        path: the output file or folder.
        overwrite: an existing output may be replaced (by one of the same kind).
        kind: ``"file"``, ``"folder"``, or None (either).
        inputs: the command's input paths (None entries are skipped).
        resume: the output is continued in place: it must exist (and be of ``kind``).
        option_name: the option's parameter name, for messages (the CLI words it as a flag).

    Raises:
        NdpError: when any rule of the module doc is broken.
    """
    named = param(option_name)
    out = Path(path)
    if str(path) == "":
        raise NdpError(f"{named} is empty")
    absolute = Path(os.path.abspath(out))
    ancestor = _existing_ancestor(absolute)
    name_max = _limit(ancestor, "PC_NAME_MAX", 255)
    path_max = _limit(ancestor, "PC_PATH_MAX", 4096)
    for part in absolute.parts:
        if len(os.fsencode(part)) > name_max:
            raise NdpError(f"{named}: the name {part[:40]}... is too long "
                           f"({len(os.fsencode(part))} bytes; the file system allows {name_max})")
    if len(os.fsencode(str(absolute))) >= path_max - 100:  # room for the temporary names
        raise NdpError(f"{named}: the path is too long ({len(os.fsencode(str(absolute)))} "
                       f"bytes; the file system allows {path_max})")
    if _exists(absolute):
        is_folder = absolute.is_dir() and not absolute.is_symlink()
        if kind is not None and is_folder != (kind == FOLDER):
            what = "a folder" if is_folder else "a file"
            raise NdpError(f"output {out} is {what}; this command writes a {kind} and never "
                           f"replaces {what} with one")
        if not overwrite and not resume and not _is_empty_folder(absolute):
            raise NdpError(f"output {out} already exists (pass {param('overwrite', True)} to "
                           f"replace it)")
    elif resume:
        raise NdpError(f"cannot resume: {out} does not exist")
    resolved = Path(os.path.realpath(absolute))
    for given in inputs:
        if given is None or str(given) == "":
            continue
        source = Path(os.path.realpath(os.path.abspath(given)))
        if resolved == source:
            raise NdpError(f"{named} {out} is the input {given}; refusing to overwrite it")
        if source in resolved.parents:
            raise NdpError(f"{named} {out} is inside the input {given}; refusing to write "
                           f"into it")
        if resolved in source.parents:
            raise NdpError(f"{named} {out} contains the input {given}; refusing to replace it")
    for parent in resolved.parents:
        what = is_dataset_or_checkpoint(parent) if parent.is_dir() else None
        if what:
            raise NdpError(f"{named} {out} is inside the {what} {parent}; refusing to write "
                           f"into it")
    if overwrite and not resume and absolute.is_dir() and not absolute.is_symlink():
        foreign = foreign_files(absolute)
        if foreign:
            shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more"
                                               if len(foreign) > 3 else "")
            raise NdpError(f"{named} {out} holds files ndp-il did not write ({shown}); "
                           f"{param('overwrite', True)} never deletes them: choose a new or empty "
                           f"folder")
    ancestor = _existing_ancestor(resolved)
    if not ancestor.is_dir():
        raise NdpError(f"{named} {out}: {ancestor} is not a folder")
    try:
        read_only = bool(os.statvfs(ancestor).f_flag & os.ST_RDONLY)
    except OSError:
        read_only = False
    if read_only:
        raise NdpError(f"{named} {out}: {ancestor} is on a read-only file system")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise NdpError(f"{named} {out}: no permission to write in {ancestor}")
    _probe_write(ancestor, out, named)
    return out


def _probe_write(folder: Path, out: Path, option: str) -> None:
    """Create and remove an empty file in ``folder``: what permission bits cannot tell.

    ``/proc`` and ``/sys`` pass ``os.access`` as root yet take no new files; their free space
    reads 0 B, which would otherwise be reported as a full disk.
    """
    probe = folder / f".ndp-il-probe-{os.getpid()}-{os.urandom(4).hex()}"
    try:
        os.close(os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
    except OSError as err:
        if err.errno in (errno.ENOSPC, errno.EDQUOT):  # full: said by the write itself
            return
        raise NdpError(f"{option} {out}: {folder} is not a folder files can be written in "
                       f"({err.strerror})") from None
    with contextlib.suppress(OSError):
        os.unlink(probe)


def check_free_space(out: str | os.PathLike, needed: int, what: str) -> None:
    """Refuse ``what`` (one line) when the file system of ``out`` has under ``needed`` bytes."""
    probe = _existing_ancestor(Path(os.path.abspath(out)) / "x")
    free = shutil.disk_usage(probe).free
    if needed > free:
        raise NdpError(f"{what} needs about {_size(needed)} on disk, but {probe} has "
                       f"{_size(free)} free")


def _size(count: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if count < 1000:
            return f"{count:.0f} {unit}" if unit == "B" else f"{count:.1f} {unit}"
        count /= 1000
    return f"{count:.1f} TB"


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _stale_owner(candidate: Path, final: Path) -> bool:
    """Whether ``candidate`` is a temporary folder of ``final`` that no live write uses."""
    try:
        owner = json.loads((candidate / OWNER_FILE).read_text())
        name, pid = owner.get("name"), int(owner.get("pid", -1))
    except (OSError, ValueError, TypeError, AttributeError):
        # no owner.json: a writer recreated the folder after its removal; the name tells
        found = re.fullmatch(rf"\.(.*){re.escape(TMP_MARK)}(\d+)-[^/]*\.tmp", candidate.name)
        if found is None:
            return False
        name, pid = found.group(1), int(found.group(2))
        if name != final.name[:_TMP_PREFIX_CHARS]:
            return False
        name = final.name
    if name != final.name:
        return False
    if pid == os.getpid():
        return Path(os.path.abspath(candidate)) not in _ACTIVE
    return not _pid_alive(pid)


def remove_stale_temporaries(final: str | os.PathLike) -> list[Path]:
    """Remove the temporary folders of ``final`` that no live write uses; return them.

    Stale: its process is gone (killed), or it is this process's and no longer in use (a late
    writer recreated it after a failed write had removed it). A stale folder that holds the
    previous output moved aside (the kill came between the two renames of a replacement on a
    file system without an atomic exchange) puts it back first when ``final`` is missing.
    """
    final = Path(final)
    parent = final.parent if str(final.parent) else Path(".")
    removed = []
    if not parent.is_dir():
        return removed
    for candidate in parent.glob(f".*{TMP_MARK}*.tmp"):
        if not candidate.is_dir() or not _stale_owner(candidate, final):
            continue
        previous = candidate / OLD_NAME
        if _exists(previous) and not _exists(final):
            os.replace(previous, final)
        shutil.rmtree(candidate, ignore_errors=True)
        removed.append(candidate)
    return removed


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux ``renameat2(RENAME_EXCHANGE)``); False if unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EXDEV):
        return False
    raise OSError(code, os.strerror(code), str(b))


def _make_temporary(final: Path) -> Path:
    prefix = f".{final.name[:_TMP_PREFIX_CHARS]}{TMP_MARK}{os.getpid()}-"
    tmp_dir = None
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp_dir = Path(tempfile.mkdtemp(prefix=prefix, suffix=".tmp", dir=final.parent))
        _ACTIVE.add(Path(os.path.abspath(tmp_dir)))
        (tmp_dir / OWNER_FILE).write_text(json.dumps({"name": final.name, "pid": os.getpid()}))
    except OSError as err:
        if tmp_dir is not None:  # a full disk can refuse owner.json: leave no folder
            _release_temporary(tmp_dir)
        reason = describe_write_failure(err)
        kept = "the existing one is kept" if _exists(final) else "nothing was written"
        raise OutputWriteError(f"cannot write {final} ({reason}); {kept}", reason) from None
    return tmp_dir


def _release_temporary(tmp_dir: Path) -> None:
    shutil.rmtree(tmp_dir, ignore_errors=True)
    _ACTIVE.discard(Path(os.path.abspath(tmp_dir)))


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, *, overwrite: bool = False, kind: str | None = None,
                  inputs: Iterable[str | os.PathLike | None] = ()) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; move it to ``path`` when the block succeeds.

    Args:
        path: final file or folder.
        overwrite: replace an existing ``path`` (of the same kind); otherwise refuse it before
            any work is done.
        kind: ``"file"``, ``"folder"`` or None (either); the written result must be of it.
        inputs: the input paths the output must stay clear of (:func:`check_output`).

    The temporary path is not created: the caller writes a file or creates a folder there
    (writers that insist on creating their root, such as ``LeRobotDataset.create``, work).
    An existing ``path`` is swapped for the new one in one atomic step where the file system
    allows (Linux), else by two renames that a later run repairs if killed in between.

    On an exception the temporary output is removed and ``path`` is left as it was.
    """
    final = check_output(path, overwrite=overwrite, kind=kind, inputs=inputs)
    remove_stale_temporaries(final)
    tmp_dir = _make_temporary(final)
    tmp = tmp_dir / final.name
    try:
        yield tmp
        if not _exists(tmp):
            raise NdpError(f"nothing was written for {final}")
        written_folder = tmp.is_dir() and not tmp.is_symlink()
        if kind is not None and written_folder != (kind == FOLDER):
            raise NdpError(f"{final}: expected a {kind} to be written")
        if written_folder:
            write_manifest(tmp)
        if _exists(final):
            if not overwrite and not _is_empty_folder(final):  # appeared while writing
                raise NdpError(f"output {final} already exists (pass {param('overwrite', True)} to "
                           f"replace it)")
            if (final.is_dir() and not final.is_symlink()) != written_folder:
                raise NdpError(f"output {final} changed kind while it was being written")
            if not _exchange(tmp, final):
                os.replace(final, tmp_dir / OLD_NAME)
                os.replace(tmp, final)
        else:
            os.replace(tmp, final)
    except Exception as err:
        # a write failure is restated for ``final`` (a writer's own message names the
        # temporary path): errors that carry their cause (the dataset writer's, a nested
        # output's), OS errors, and anything raised on a full disk; other errors pass as they are
        reason = getattr(err, "reason", None)
        if reason is None and not isinstance(err, NdpError):
            reason = describe_write_failure(err, final)
            if not isinstance(err, OSError) and reason != NO_SPACE:
                reason = None
        if reason is not None:
            kept = "the existing one is kept" if _exists(final) else "nothing was written"
            raise OutputWriteError(f"cannot write {final} ({reason}); {kept}", reason) from None
        raise
    finally:
        _release_temporary(tmp_dir)


def replace_file(path: str | os.PathLike, write) -> Path:
    """Call ``write(tmp)`` on a temporary sibling of ``path``, then rename it onto ``path``.

    For files rewritten in place (collection metadata, expert checkpoints): readers see the
    old or the new file, never half of one. The temporary name keeps ``path``'s suffix, since
    some writers (Stable-Baselines3's ``save``) append one otherwise.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem[:_TMP_PREFIX_CHARS]}.tmp{os.getpid()}{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def replace_text(path: str | os.PathLike, text: str) -> Path:
    """:func:`replace_file` for a UTF-8 text file (its folder is created if missing)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return replace_file(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


LOCK_DIR = Path(tempfile.gettempdir()) / "ndp-il-locks"


def lock_path(path: str | os.PathLike) -> Path:
    """The lock file of the output ``path`` (:func:`lock_output`)."""
    resolved = os.path.realpath(os.path.abspath(path))
    return LOCK_DIR / (hashlib.sha256(os.fsencode(resolved)).hexdigest()[:32] + ".lock")


_HELD: dict[Path, Any] = {}  # lock file -> its open handle, for the locks this process holds


@contextlib.contextmanager
def lock_output(path: str | os.PathLike, option: str = "--out", *,
                reentrant: bool = False) -> Iterator[None]:
    """Hold an exclusive lock on the output ``path`` while the block runs.

    Two commands writing one output at once (two ``collect --resume`` on one dataset, say)
    would interleave their files; the second is refused in one line. The lock is an ``flock``
    on a file named by a hash of the resolved path in :data:`LOCK_DIR`, not a file beside the
    output (which would change the folder it guards); the kernel drops it when the last
    process holding it ends, even by SIGKILL. It guards processes of one machine (not across
    NFS clients). A child that writes the output on this process's behalf (the dataset writer)
    holds it too (:func:`held_lock`), so the output stays locked until the child is done, even
    when this process dies first.

    Args:
        path: The output.
        option: The option that named it (for the message).
        reentrant: Go on without a second lock if this process holds it already (a library
            call inside a command that locked its output); otherwise a second lock of one
            process is refused like another process's.

    Raises:
        NdpError: another process holds the lock (its pid is named).
    """
    try:
        LOCK_DIR.mkdir(parents=True, exist_ok=True)
        file = lock_path(path)
        if reentrant and file in _HELD:
            yield
            return
        handle = open(file, "a+")  # noqa: SIM115 - held for the block
    except OSError:  # no usable temporary folder: run unguarded rather than not at all
        yield
        return
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            raise NdpError(f"{option} {path} is being written by {holder}; wait for it to "
                           f"finish or stop it") from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"ndp-il pid {os.getpid()}")
        handle.flush()
        _HELD[file] = handle
        yield
    finally:
        if _HELD.get(file) is handle:
            del _HELD[file]
        handle.close()


def held_lock(path: str | os.PathLike) -> int | None:
    """The file descriptor of this process's lock on the output ``path`` (None: not held)."""
    handle = _HELD.get(lock_path(path))
    return None if handle is None else handle.fileno()


def output_locked(path: str | os.PathLike) -> bool:
    """Whether a process (this one included) holds the lock on the output ``path``."""
    try:
        with open(lock_path(path), "a+") as handle:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            return False
    except OSError:  # no lock file can be made: nobody can hold one
        return False


def wait_for_output(path: str | os.PathLike, timeout_s: float) -> bool:
    """Wait until no process writes the output ``path`` (its lock is free).

    Returns:
        False if one still does after ``timeout_s`` seconds (e.g. the dataset writer of a
        collection killed a moment ago, which finishes on its own).
    """
    deadline = time.monotonic() + timeout_s
    while output_locked(path):
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.1)
    return True
