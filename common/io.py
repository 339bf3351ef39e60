"""Atomic file writes: a reader (or a run killed mid-write) never sees half a file.

Every writer goes through a temporary file beside the target, fsynced, given ordinary
permissions (0666 & ~umask, not mkstemp's 0600) and renamed over the target, which is
atomic on one file system. On an error the temporary is removed and the old file stays.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on leaving the block without an error it
    is renamed over ``path``, on an error it is removed (``path`` keeps its old content).

    For writers that take a file name (matplotlib's ``savefig``, PIL's ``save``). The
    temporary's name ends in ``.tmp``, so pass the format explicitly (``format="png"``),
    and give ``np.save`` an open file (``open(tmp, "wb")``): it appends ``.npy`` to a name
    without it.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield Path(tmp)
        fd = os.open(tmp, os.O_RDONLY)  # the writer has closed it: flush its data to disk
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; results are ordinary files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_atomic(path: str | os.PathLike, data: str | bytes) -> None:
    """Write ``data`` (text or bytes) to ``path`` atomically (see ``atomic_path``)."""
    mode = "wb" if isinstance(data, bytes) else "w"
    with atomic_path(path) as tmp, open(tmp, mode) as fh:
        fh.write(data)


def write_json(path: str | os.PathLike, obj) -> None:
    """``obj`` as indented JSON (numpy scalars as floats) with a final newline, atomically."""
    write_atomic(path, json.dumps(obj, indent=2, sort_keys=False, default=float) + "\n")


def markdown_table(header: list[str], rows: list[list]) -> str:
    """A GitHub-flavoured Markdown table; cells are written with ``str``."""
    line = lambda cells: "| " + " | ".join(str(c) for c in cells) + " |"
    return "\n".join([line(header), line(["---"] * len(header)), *(line(r) for r in rows)])
