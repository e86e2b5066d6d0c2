"""argparse types for the files and folders a command writes, checked before any work is done.

A wrong output path (an existing folder where a file goes, a file where a folder goes, a folder that
cannot be made) then fails at once with the fix, not with a traceback after the episodes have run.
Every command of the three layers takes them from here.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Callable


def _check_above(path: Path, text: str) -> None:
    """The nearest existing folder above ``path`` is a folder this process may write in."""
    for above in path.absolute().parents:
        if above.exists():
            if not above.is_dir():
                raise argparse.ArgumentTypeError(f"{text}: {above} is a file, so no folder can be made there; "
                                                 "give a path under a folder")
            if not os.access(above, os.W_OK | os.X_OK):
                raise argparse.ArgumentTypeError(f"{text}: no permission to write in {above}; give a path "
                                                 "under a folder you can write to")
            return


def output_file(suffix: str = "", example: str = "out.json") -> Callable[[str], Path]:
    """The type of an option naming a file to write (its folders are made when it is written): not an
    existing folder, and ending in ``suffix`` where one is given (``".png"``: the format written).
    ``example``: a file name to suggest inside a folder given instead."""
    def file_path(text: str) -> Path:
        path = Path(text).expanduser()
        example_path = f"e.g. {path / (('out' + suffix) if suffix else example)}"
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"{text} is a folder; name a file in it, {example_path}")
        if path.exists() and not path.resolve().is_file():  # /dev/stdout, /dev/null, a pipe: written straight
            return path
        if suffix and path.suffix.lower() != suffix:
            raise argparse.ArgumentTypeError(f"{text}: the file is written as {suffix[1:].upper()}; "
                                             f"give a name ending in {suffix}")
        _check_above(path, text)
        return path
    return file_path


def output_folder(text: str) -> Path:
    """argparse type: a folder to write into (made if missing), not an existing file."""
    path = Path(text).expanduser()
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file; name a folder (it is made if missing)")
    _check_above(path, text)
    return path
