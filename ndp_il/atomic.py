"""The one guarded output path: check an output, write it to a temporary sibling, then rename.

Every command that writes ``--out`` goes through :func:`check_output` (the CLI runs it before
any work, from the command's :class:`OutputSpec`) and writes through :func:`atomic_output`
(or :func:`replace_file` for files rewritten in place). The rules, each a one-line
:class:`~ndp_il.errors.NdpError`:

- an existing output (other than an empty folder) is refused unless ``overwrite``;
  ``overwrite`` never replaces a folder with a file or a file with a folder;
- an output is never, contains, or sits inside one of the command's inputs, and never sits
  inside an existing LeRobot dataset or ndp-il checkpoint (it would corrupt it);
- the path must be writable: a read-only file system, a missing permission, a parent that is
  a file, or a name or path too long for the file system are stated before work starts.

Temporary folders are named ``.<name>.ndp-<pid>-<random>.tmp`` beside the output and hold an
``owner.json``. They are removed when the write fails; one left by a process that was killed
(its pid is gone) is removed by the next write of the same output, which first puts back a
previous output the killed process had moved aside.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from ndp_il.errors import NdpError

FILE, FOLDER = "file", "folder"
TMP_MARK = ".ndp-"
OWNER_FILE = "owner.json"
OLD_NAME = "previous"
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
        kind: ``"file"`` or ``"folder"``.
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


def _is_dataset_or_checkpoint(folder: Path) -> str | None:
    if (folder / "meta" / "info.json").is_file():
        return "LeRobot dataset"
    if (folder / "config.json").is_file() and (folder / "model.safetensors").is_file():
        return "ndp-il checkpoint"
    return None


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
                 option: str = "--out") -> Path:
    """Check that ``path`` may be written; return it as a Path.

    Args:
        path: the output file or folder.
        overwrite: an existing output may be replaced (by one of the same kind).
        kind: ``"file"``, ``"folder"``, or None (either).
        inputs: the command's input paths (None entries are skipped).
        resume: the output is continued in place: it must exist (and be of ``kind``).
        option: the option's name, for messages.

    Raises:
        NdpError: when any rule of the module doc is broken.
    """
    out = Path(path)
    if str(path) == "":
        raise NdpError(f"{option} is empty")
    absolute = Path(os.path.abspath(out))
    ancestor = _existing_ancestor(absolute)
    name_max = _limit(ancestor, "PC_NAME_MAX", 255)
    path_max = _limit(ancestor, "PC_PATH_MAX", 4096)
    for part in absolute.parts:
        if len(os.fsencode(part)) > name_max:
            raise NdpError(f"{option}: the name {part[:40]}... is too long "
                           f"({len(os.fsencode(part))} bytes; the file system allows {name_max})")
    if len(os.fsencode(str(absolute))) >= path_max - 100:  # room for the temporary names
        raise NdpError(f"{option}: the path is too long ({len(os.fsencode(str(absolute)))} "
                       f"bytes; the file system allows {path_max})")
    if _exists(absolute):
        is_folder = absolute.is_dir() and not absolute.is_symlink()
        if kind is not None and is_folder != (kind == FOLDER):
            what = "a folder" if is_folder else "a file"
            raise NdpError(f"output {out} is {what}; this command writes a {kind} and never "
                           f"replaces {what} with one")
        if not overwrite and not resume and not _is_empty_folder(absolute):
            raise NdpError(f"output {out} already exists (pass --overwrite to replace it)")
    elif resume:
        raise NdpError(f"cannot resume: {out} does not exist")
    resolved = Path(os.path.realpath(absolute))
    for given in inputs:
        if given is None or str(given) == "":
            continue
        source = Path(os.path.realpath(os.path.abspath(given)))
        if resolved == source:
            raise NdpError(f"{option} {out} is the input {given}; refusing to overwrite it")
        if source in resolved.parents:
            raise NdpError(f"{option} {out} is inside the input {given}; refusing to write "
                           f"into it")
        if resolved in source.parents:
            raise NdpError(f"{option} {out} contains the input {given}; refusing to replace it")
    for parent in resolved.parents:
        what = _is_dataset_or_checkpoint(parent) if parent.is_dir() else None
        if what:
            raise NdpError(f"{option} {out} is inside the {what} {parent}; refusing to write "
                           f"into it")
    ancestor = _existing_ancestor(resolved)
    if not ancestor.is_dir():
        raise NdpError(f"{option} {out}: {ancestor} is not a folder")
    try:
        read_only = bool(os.statvfs(ancestor).f_flag & os.ST_RDONLY)
    except OSError:
        read_only = False
    if read_only:
        raise NdpError(f"{option} {out}: {ancestor} is on a read-only file system")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise NdpError(f"{option} {out}: no permission to write in {ancestor}")
    return out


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


def remove_stale_temporaries(final: str | os.PathLike) -> list[Path]:
    """Remove the temporary folders of ``final`` left by killed processes; return them.

    A stale folder that holds the previous output moved aside (the kill came between the two
    renames of a replacement on a file system without an atomic exchange) puts it back first
    when ``final`` is missing.
    """
    final = Path(final)
    parent = final.parent if str(final.parent) else Path(".")
    removed = []
    if not parent.is_dir():
        return removed
    for candidate in parent.glob(f".*{TMP_MARK}*.tmp"):
        try:
            owner = json.loads((candidate / OWNER_FILE).read_text())
        except (OSError, ValueError):
            continue
        if owner.get("name") != final.name or _pid_alive(int(owner.get("pid", -1))):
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
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp_dir = Path(tempfile.mkdtemp(prefix=prefix, suffix=".tmp", dir=final.parent))
        (tmp_dir / OWNER_FILE).write_text(json.dumps({"name": final.name, "pid": os.getpid()}))
    except OSError as err:
        raise NdpError(f"cannot write {final}: {describe_write_failure(err)}") from None
    return tmp_dir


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
        if _exists(final):
            if not overwrite and not _is_empty_folder(final):  # appeared while writing
                raise NdpError(f"output {final} already exists (pass --overwrite to replace it)")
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
        shutil.rmtree(tmp_dir, ignore_errors=True)


@contextlib.contextmanager
def set_aside(path: str | os.PathLike, *, active: bool = True) -> Iterator[Path | None]:
    """Move an existing output aside while its replacement is built in place at ``path``.

    For outputs that must be built where they live (an expert's folder checkpoints and
    resumes in place): the old output goes into an owned temporary folder beside ``path``;
    if the block fails or is interrupted, the new, partial output is removed and the old one
    put back; when it succeeds the old one is deleted. A process killed inside the block
    leaves the old output in that temporary folder, which the next write of ``path`` puts
    back if ``path`` is missing (:func:`remove_stale_temporaries`).

    Args:
        path: the existing output.
        active: False: do nothing (``path`` is new or continued).

    Yields:
        The temporary folder holding the old output, or None when inactive.
    """
    if not active:
        yield None
        return
    final = Path(path)
    remove_stale_temporaries(final)
    tmp_dir = _make_temporary(final)
    os.replace(final, tmp_dir / OLD_NAME)
    try:
        yield tmp_dir
    except BaseException:
        if _exists(final):
            _remove(final)
        os.replace(tmp_dir / OLD_NAME, final)
        shutil.rmtree(tmp_dir, ignore_errors=True)
        raise
    shutil.rmtree(tmp_dir, ignore_errors=True)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()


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
