"""The one way pamae writes an output: to a temporary sibling that replaces the output only
when complete, so a failed or killed step never leaves a half-written file or directory
(the ground floor: imports no pamae module).

    with atomic_file(OUT, overwrite=...) as tmp:        write tmp; it becomes OUT on success
    with atomic_directory(OUT, overwrite, looks_ours, what) as tmp:   the same for a directory

Temporaries are named `.OUT.<random>` beside OUT; a writer removes the ones a killed writer of
the same output left, unless the output is `shared` (several processes may write the same
content at once, as parallel fine-tunes do a context cache: they must not delete each other's).
"""

from __future__ import annotations

import glob
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path


def check_replaceable(path: Path, looks_ours: Callable[[Path], bool], what: str) -> None:
    """Refuse to let --overwrite delete a directory that is not `what` a pamae step wrote, or
    one whose loss would be a disaster: the working directory, one of its parents, home, /."""
    path = Path(path)
    if not path.exists():
        return
    resolved, cwd = path.resolve(), Path.cwd().resolve()
    if resolved in (cwd, Path.home().resolve(), Path(resolved.anchor)) or resolved in cwd.parents:
        raise ValueError(
            f"--overwrite refuses to replace {path}: it is the working directory, a parent of it, or home"
        )
    if not path.is_dir() or not looks_ours(path):
        raise ValueError(
            f"--overwrite refuses to replace {path}: it is not {what} written by pamae; "
            "move it away or pick another path"
        )


def remove_stale_temporaries(path: Path) -> None:
    """Delete the `.NAME.*` temporaries that a killed writer of `path` left beside it."""
    for stale in path.parent.glob(f".{glob.escape(path.name)}.*"):
        if stale.is_dir():
            shutil.rmtree(stale, ignore_errors=True)
        else:
            stale.unlink(missing_ok=True)


def umask() -> int:
    """The process's umask (reading it means setting it: set it straight back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextmanager
def atomic_directory(
    out_dir: Path, overwrite: bool, looks_ours: Callable[[Path], bool], what: str
) -> Iterator[Path]:
    """Yield a temporary directory that replaces `out_dir` only if the block succeeds; with
    `overwrite`, only a directory that `looks_ours` recognizes is replaced. Without it, a writer
    that finds `out_dir` taken when it is done (another writer was faster) fails and leaves
    the other's directory as it is."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise FileExistsError(f"{out_dir} already exists; pass --overwrite to replace it")
    if overwrite:
        check_replaceable(out_dir, looks_ours, what)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out_dir)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~umask())  # mkdtemp's 0700, as a plain mkdir would have made it
        if overwrite and out_dir.exists():
            shutil.rmtree(out_dir)
        try:
            os.rename(tmp, out_dir)  # fails on an existing non-empty directory
        except OSError as err:
            if out_dir.exists():
                raise FileExistsError(
                    f"{out_dir} was written by another process meanwhile; left as it is"
                ) from err
            raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


@contextmanager
def atomic_file(path: Path, overwrite: bool = False, shared: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside `path` that replaces it only if the block succeeds. Without
    `overwrite` the file is published with a hard link, which fails if another writer has
    published it meanwhile, so two writers of one output cannot both succeed."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; pass --overwrite to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    if not shared:
        remove_stale_temporaries(path)
    handle, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(handle)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~umask())  # mkstemp's 0600, as a plain open() would have made it
        if overwrite:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)
            except FileExistsError:
                raise FileExistsError(
                    f"{path} was written by another process meanwhile; left as it is"
                ) from None
    finally:
        tmp.unlink(missing_ok=True)
