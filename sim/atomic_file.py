"""Write a file so that a crash never leaves it half written: a temporary file beside it, then rename."""

from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path


def write_text_atomic(path: str | Path, text: str, mode: int | None = None) -> Path:
    """Replace ``path`` with ``text`` in one rename (POSIX); ``mode`` sets its permission bits (default:
    those of the file it replaces, else what ``open`` would give under the umask).

    A symbolic link is followed: the file it names is replaced, not the link. Something that is not a
    regular file (``/dev/stdout``, a pipe) cannot be renamed over and is written straight."""
    path = Path(path)
    if path.is_symlink():
        path = path.resolve()
    if path.exists() and not path.is_file():
        with path.open("w") as f:
            f.write(text)
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    if mode is None and path.exists():
        mode = stat.S_IMODE(path.stat().st_mode)
    tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies, as for open()
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        if mode is not None:
            os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
