"""Write files and folders atomically: into a temporary sibling first, then rename.

Readers never see a half-written result, and an existing output is refused unless
``overwrite`` is set (it is then replaced only once the new one is complete).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from ndp_il.errors import NdpError


def check_writable(path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Return ``path`` as a Path; raise :class:`NdpError` if it exists and ``overwrite`` is off."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise NdpError(f"output {path} already exists (pass --overwrite to replace it)")
    return path


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def replace_file(path: str | os.PathLike, write) -> Path:
    """Call ``write(tmp)`` on a temporary sibling of ``path``, then rename it onto ``path``.

    For files rewritten in place (checkpoints every epoch, collection metadata): readers see the
    old or the new file, never half of one. The temporary name keeps ``path``'s suffix, since
    some writers (Stable-Baselines3's ``save``) append one otherwise.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def replace_text(path: str | os.PathLike, text: str) -> Path:
    """:func:`replace_file` for a text file."""
    return replace_file(path, lambda tmp: tmp.write_text(text))


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, *, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; move it to ``path`` when the block succeeds.

    Args:
        path: final file or folder.
        overwrite: replace an existing ``path``; otherwise refuse it before any work is done.

    The temporary path is not created: the caller writes a file or creates a folder there
    (writers that insist on creating their root, such as ``LeRobotDataset.create``, work).

    On an exception the temporary output is removed and ``path`` is left as it was.
    """
    final = check_writable(path, overwrite)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp_dir = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent))
    tmp = tmp_dir / final.name
    try:
        yield tmp
        if not tmp.exists():
            raise NdpError(f"nothing was written for {final}")
        if final.exists() or final.is_symlink():
            backup = tmp_dir / f"{final.name}.old"
            os.replace(final, backup)
        os.replace(tmp, final)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
