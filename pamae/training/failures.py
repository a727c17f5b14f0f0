"""What a failed training run reports and leaves behind.

A write that fails (a full disk, a quota, a lost mount) is reported as what it is: the file,
the errno and the free space of its file system; torch's checkpoint writer hides the OSError
behind a RuntimeError ("unexpected pos ..."), so a checkpoint write is reported the same way.
A run that stops before its first checkpoint leaves nothing that looks like a run: the folder it
made is removed (config.yaml and losses.csv alone would make `--overwrite` and `--resume` take
it for one); a run with a checkpoint keeps its folder, which `--resume` continues.
"""

from __future__ import annotations

import errno
import shutil
from dataclasses import dataclass
from pathlib import Path

DISK_ERRNOS = (errno.ENOSPC, errno.EDQUOT)


def size_text(count: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if count < 1000:
            return f"{count:.0f} {unit}" if unit == "B" else f"{count:.1f} {unit}"
        count /= 1000
    return f"{count:.1f} TB"


def free_space(path: Path) -> str:
    """ "N free of M on the file system of DIR" for the nearest existing folder of `path`."""
    folder = Path(path).absolute()
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        usage = shutil.disk_usage(folder)
    except OSError as err:
        return f"free space of {folder} unknown ({err.strerror})"
    return f"{size_text(usage.free)} free of {size_text(usage.total)} on the file system of {folder}"


def write_failure(path: Path, err: BaseException) -> OSError:
    """The OSError to raise for a failed write of `path`: its errno where one is known (torch's
    writer gives none), the system's words and the free space."""
    code = err.errno if isinstance(err, OSError) else None
    if code is not None:
        what = f"[Errno {code} {errno.errorcode.get(code, '?')}] {err.strerror or err}"
    else:
        what = f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''} (no errno given)"
    return OSError(code, f"could not write {path}: {what}; {free_space(path)}")


@dataclass
class UnfinishedRun:
    """The folder a run writes in, once prepared, and whether this run made it (so may remove it)."""

    work: Path | None = None
    owned: bool = False

    def start(self, work: Path, owned: bool) -> None:
        self.work, self.owned = work, owned

    def discard(self, err: BaseException) -> None:
        """After `err` stopped the run: remove the folder if it holds no checkpoint and is this
        run's own, and add a note to `err` saying what is left; a disk error also gets the free space."""
        if isinstance(err, OSError) and err.errno in DISK_ERRNOS and "free of" not in str(err):
            err.add_note(free_space(Path(err.filename or self.work or ".")))
        work = self.work
        if work is None or not work.is_dir():
            return
        checkpoint = work / "last.pt"
        if checkpoint.exists():
            err.add_note(f"the last checkpoint, {checkpoint}, is kept: --resume continues from it")
        elif self.owned:
            shutil.rmtree(work, ignore_errors=True)
            err.add_note(f"no checkpoint had been written: {work} was removed")
