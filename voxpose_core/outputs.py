"""Output files of the offline commands: refused at start when they cannot be written, and
never left half-written under their own name.

- :func:`check_output` is called before the work starts (an hour of training must not end in
  "permission denied"): the directory must exist and take a new file.
- :func:`atomic_output` gives a temporary name next to the output (``<name>.partial``); the
  file takes its real name only once it is complete, and is removed when writing fails (disk
  full, an error, Ctrl-C). A ``.partial`` file left by a killed process is, by its name, not a
  finished output.

Failures are :class:`~voxpose_core.errors.OutputError` naming the output file and the problem,
which the ``voxpose`` command prints as one line.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from .errors import OutputError, VoxposeError

PARTIAL_SUFFIX = ".partial"


def partial_path(path) -> Path:
    """The temporary name of an output being written: ``<name>.partial``."""
    p = Path(path)
    return p.with_name(p.name + PARTIAL_SUFFIX)


def check_output(path, make_parents: bool = False) -> Path:
    """Refuse an output path that cannot be written, before any work is done.

    Parameters
    ----------
    path : str or Path
    make_parents : bool
        Create the missing directories (``voxpose synth`` does).

    Raises
    ------
    OutputError
        The path is a directory, its directory is missing (or not one), or a file cannot be
        created there (permissions, a read-only file system, no space or inodes left).
    """
    p = Path(path)
    if p.is_dir():
        raise OutputError(f"{p}: is a directory, expected a file name")
    parent = p.parent if str(p.parent) else Path(".")
    if make_parents and not parent.exists():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputError(f"{p}: cannot create the directory {parent}: "
                              f"{e.strerror or e}") from None
    if not parent.exists():
        raise OutputError(f"{p}: cannot write: the directory {parent} does not exist")
    if not parent.is_dir():
        raise OutputError(f"{p}: cannot write: {parent} is not a directory")
    try:
        fd, probe = tempfile.mkstemp(dir=parent, prefix=f".{p.name}.", suffix=".probe")
    except OSError as e:
        raise OutputError(f"{p}: cannot write in {parent}: {e.strerror or e}") from None
    os.close(fd)
    os.unlink(probe)
    return p


@contextmanager
def atomic_output(path) -> Iterator[Path]:
    """Write an output under a temporary name; rename it to ``path`` when the block succeeds.

    Yields the temporary path (``<name>.partial``). When the block raises (a failed write, an
    error, KeyboardInterrupt) the temporary file is removed and the exception goes on, an
    ``OSError`` as an :class:`OutputError` naming ``path``; an existing ``path`` is left as it
    was.
    """
    p = Path(path)
    tmp = partial_path(p)

    def discard() -> None:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass

    try:
        yield tmp
    except VoxposeError:
        discard()
        raise
    except OSError as e:
        discard()
        raise OutputError(f"{p}: cannot write: {e.strerror or e}; nothing written") from None
    except BaseException:
        discard()
        raise
    try:
        os.replace(tmp, p)
    except OSError as e:
        discard()
        raise OutputError(f"{p}: cannot rename {tmp.name} to it: {e.strerror or e}") from None
