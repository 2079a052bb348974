"""Writing files so that a reader never sees a partial one (the harness's one helper)."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


def not_a_folder(out: Path) -> str | None:
    """Why `out` cannot be (or become) an output folder: the message naming the file in the
    way (`out` itself or one of its parents), or None when it can."""
    out = Path(out)
    for p in (out, *out.parents):
        if p.exists():
            return None if p.is_dir() else f"--out {out}: {p} is a file, not a folder"
    return None


def atomic_write(path: Path, data: str | bytes) -> None:
    """Write `data` to `path` through a uniquely named temporary file in the same folder
    (`.NAME.tmp-*`, so a crashed writer's leftovers are recognisable), flushed to disk
    and renamed into place. The file ends up world-readable (0644) like an ordinary file,
    not private like the temporary one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.tmp-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
