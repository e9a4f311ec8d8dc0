"""Atomic file writes: a temporary file in the target's folder, fsync, then rename."""
from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
import threading
from pathlib import Path
from typing import Iterator

from touchgrasp.errors import TouchgraspError


def file_sha256(path: str | os.PathLike) -> str:
    """The sha256 of a file's bytes, hex: how a report names the grasp file it was run on."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def check_writable(path: str | os.PathLike, overwrite: bool) -> Path:
    """``path`` as a Path, refusing one that exists (unless ``overwrite``), is a folder, or lies
    under a file: the checks a writer makes before its work, so that none is lost to them."""
    path = Path(path)
    if path.is_dir():
        raise TouchgraspError(f"{path}: is a folder, not a file to write")
    if path.exists() and not overwrite:
        raise TouchgraspError(f"{path}: exists; pass overwrite=True (CLI: --force) to replace it")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:  # the folder it would be created in
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise TouchgraspError(f"{path}: {parent} is a file, not a folder to write into")
    return path


_UMASK_LOCK = threading.Lock()


def _umask() -> int:
    """The process umask. Reading it means setting it, so threads writing at once (the parallel
    CoACD cache writes) take turns; otherwise one could read the 0 another set for a moment."""
    with _UMASK_LOCK:
        umask = os.umask(0)
        os.umask(umask)
    return umask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` in one rename.

    On any exception the temporary file is removed and ``path`` is left as it was.
    The temporary name keeps the suffix, so writers that choose a format by extension work.
    """
    path = check_writable(path, overwrite)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    except OSError as e:  # a read-only or full disk, no permission: the path's problem, said as such
        raise TouchgraspError(f"{path}: cannot write here ({e.strerror or e})") from None
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp creates files 0600; give the result the permissions a plain open() would.
    umask = _umask()
    os.chmod(tmp_path, 0o666 & ~umask)
    try:
        yield tmp_path
        # again after the writer: some (safetensors) replace the file and bring back 0600
        os.chmod(tmp_path, 0o666 & ~umask)
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def write_bytes_atomic(path: str | os.PathLike, data: bytes, overwrite: bool = False) -> Path:
    with atomic_path(path, overwrite) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike, text: str, overwrite: bool = False) -> Path:
    return write_bytes_atomic(path, text.encode("utf-8"), overwrite)
