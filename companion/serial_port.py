"""One program per serial port: who holds a device, and how a program keeps it to itself.

Linux lets two processes open one tty, and the line settings (speed among them) belong to the tty: a
second opener that sets another baud, as pymavlink does on open, changes the first one's link, and the
two then share out the incoming bytes. ``holders`` lists the processes that have a device open (those
whose ``/proc/PID/fd`` this user may read); ``claim`` sets TIOCEXCL on an opened port, so that a later
open by anyone but root fails with EBUSY (tty_ioctl(4)).
"""

from __future__ import annotations

import fcntl
import os
import termios
from pathlib import Path


def holders(device: str, proc: Path = Path("/proc")) -> list[int]:
    """Process ids, other than this one, with ``device`` open (an empty list where /proc is not readable)."""
    try:
        target = os.path.realpath(device)
    except OSError:
        return []
    found = []
    for entry in proc.glob("[0-9]*"):
        if int(entry.name) == os.getpid():
            continue
        try:
            fds = list((entry / "fd").iterdir())
        except OSError:  # another user's process, or one that has just ended
            continue
        for fd in fds:
            try:
                if os.readlink(fd) == target:
                    found.append(int(entry.name))
                    break
            except OSError:
                continue
    return sorted(found)


def claim(conn) -> bool:
    """TIOCEXCL on a pymavlink serial connection's port; False for any other connection (or no tty)."""
    port = getattr(conn, "port", None)
    fileno = getattr(port, "fileno", None)
    if fileno is None or not hasattr(conn, "baud"):  # mavserial only: sockets have no TIOCEXCL
        return False
    try:
        fcntl.ioctl(fileno(), termios.TIOCEXCL)
    except OSError:
        return False
    return True
