"""The one way pamae writes an output: to a temporary sibling that replaces the output only
when complete, so a failed or killed step never leaves a half-written file or directory
(the ground floor: imports no pamae module).

    with atomic_file(OUT, overwrite=...) as tmp:        write tmp; it becomes OUT on success
    with atomic_directory(OUT, overwrite, looks_ours, what) as tmp:   the same for a directory
    with atomic_files([A, B], overwrite=...) as (ta, tb):   outputs that belong together

Temporaries are named `.OUT.<random>` beside OUT; a writer removes the ones a killed writer of
the same output left, unless the output is `shared` (several processes may write the same
content at once, as parallel fine-tunes do a context cache: they must not delete each other's).

Every writer of OUT (but a `shared` one) first takes OUT's lock, `.OUT.lock` beside it: an
exclusive flock(2), held to the end and refused to a second writer with the holder's pid, so
two writers can never remove or stage over each other's work. The kernel releases a flock when
its holder dies, so a lock file a killed writer left is not stale: the next writer takes it.

--overwrite replaces only what pamae wrote: a directory its step recognizes, or a Parquet file
whose key-value metadata names the step that wrote it (`with_step`, `parquet_step`).
"""

from __future__ import annotations

import errno
import fcntl
import glob
import os
import shutil
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

LOCK_SUFFIX = ".lock"
STEP_KEY = b"pamae.step"  # Parquet key-value metadata: the pamae step that wrote the file


class OutputBusyError(FileExistsError):
    """Another writer holds the output's lock (a FileExistsError: the CLI prints it plainly)."""


# locks this process holds: lock path -> (thread that holds it, depth), so a writer that
# already holds OUT's lock may enter another writer of OUT (a re-entrant lock per thread)
_held: dict[str, tuple[int, int]] = {}
_held_guard = threading.Lock()


def lock_path(path: Path) -> Path:
    path = Path(path)
    return path.parent / f".{path.name}{LOCK_SUFFIX}"


def _holder(fd: int) -> str:
    """The pid the lock holder wrote into the lock file (best effort: it writes just after locking)."""
    try:
        text = os.pread(fd, 32, 0).decode(errors="replace").strip()
    except OSError:
        text = ""
    return f"pid {text}" if text.isdigit() else "a process that did not record its pid yet"


NO_LOCKS = (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS)  # flock unsupported here
_warned_unlocked: set[str] = set()


def _warn_unlocked(lock: Path, err: OSError) -> None:
    if str(lock.parent) not in _warned_unlocked:
        _warned_unlocked.add(str(lock.parent))
        print(
            f"pamae: warning: {lock.parent} does not support file locks ({err.strerror}); "
            "concurrent writers of one output are not kept apart there",
            file=sys.stderr,
        )


def _acquire(lock: Path) -> int:
    """flock `lock` exclusively, or refuse; returns the open descriptor, with our pid in the file."""
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno in NO_LOCKS:  # a file system without flock: write unlocked, as before
                _warn_unlocked(lock, err)
                return fd
            if not isinstance(err, BlockingIOError):
                os.close(fd)
                raise
            holder = _holder(fd)
            os.close(fd)
            output = lock.parent / lock.name[1 : -len(LOCK_SUFFIX)]
            raise OutputBusyError(
                f"{output} is being written by another pamae process ({holder}, lock {lock}); "
                "wait for it to end, or stop it"
            ) from None
        # the previous holder unlinks the file as it releases it: if it did so between our open
        # and our flock, we hold a lock on a file nobody else will open; take the new one
        try:
            current = os.stat(lock)
        except FileNotFoundError:
            current = None
        mine = os.fstat(fd)
        if current is not None and (current.st_ino, current.st_dev) == (mine.st_ino, mine.st_dev):
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            return fd
        os.close(fd)


@contextmanager
def output_lock(path: Path) -> Iterator[None]:
    """Hold the exclusive lock of the output `path` for the block (see the module docstring);
    re-entrant within one thread, refused (OutputBusyError naming the holder's pid) to any
    other writer, in this process or another."""
    lock = lock_path(path)
    lock.parent.mkdir(parents=True, exist_ok=True)
    key, me = str(lock.resolve()), threading.get_ident()
    with _held_guard:
        thread, depth = _held.get(key, (None, 0))
        if thread == me:
            _held[key] = (me, depth + 1)
    if thread == me:
        try:
            yield
        finally:
            with _held_guard:
                _held[key] = (me, _held[key][1] - 1)
        return
    fd = _acquire(lock)
    with _held_guard:
        _held[key] = (me, 1)
    try:
        yield
    finally:
        with _held_guard:
            del _held[key]
        lock.unlink(missing_ok=True)  # while still holding it (see _acquire)
        os.close(fd)


def parquet_step(path: Path) -> str | None:
    """The pamae step recorded in a Parquet file's metadata (None: no Parquet file, or none recorded)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        metadata = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowException):
        return None
    step = metadata.get(STEP_KEY)
    return step.decode() if step is not None else None


def with_step(table, step: str):
    """A pyarrow Table whose schema metadata records `step` as its writer (see parquet_step)."""
    return table.replace_schema_metadata({**(table.schema.metadata or {}), STEP_KEY: step.encode()})


def written_by(step: str) -> Callable[[Path], bool]:
    """looks_ours of a Parquet file that `step` writes."""
    return lambda path: Path(path).is_file() and parquet_step(path) == step


def check_replaceable(path: Path, looks_ours: Callable[[Path], bool], what: str) -> None:
    """Refuse to let --overwrite delete a file or directory that is not `what` a pamae step
    wrote, or one whose loss would be a disaster: the working directory, one of its parents,
    home, /."""
    path = Path(path)
    if not path.exists():
        return
    resolved, cwd = path.resolve(), Path.cwd().resolve()
    if resolved in (cwd, Path.home().resolve(), Path(resolved.anchor)) or resolved in cwd.parents:
        raise ValueError(
            f"--overwrite refuses to replace {path}: it is the working directory, a parent of it, or home"
        )
    if not looks_ours(path):
        kind = "directory" if path.is_dir() else "file"
        raise ValueError(
            f"--overwrite refuses to replace {path}: it is not {what} written by pamae (a {kind} "
            "pamae did not write, or one written before pamae marked its outputs); move it away "
            "or pick another path"
        )


def remove_stale_temporaries(path: Path) -> None:
    """Delete the `.NAME.*` temporaries that a killed writer of `path` left beside it (its
    lock file aside: the caller holds it)."""
    for stale in path.parent.glob(f".{glob.escape(path.name)}.*"):
        if stale.name == lock_path(path).name:
            continue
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
    with output_lock(out_dir):
        if out_dir.exists() and not overwrite:
            raise FileExistsError(f"{out_dir} already exists; pass --overwrite to replace it")
        if overwrite:
            check_replaceable(out_dir, lambda p: p.is_dir() and looks_ours(p), what)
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


def _check_file_target(path: Path, overwrite: bool, looks_ours, what: str) -> None:
    if path.is_dir():
        raise ValueError(f"{path} is a directory; give the path of a file to write")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; pass --overwrite to replace it")
    if overwrite and looks_ours is not None:
        check_replaceable(path, looks_ours, what)


def check_file_outputs(
    paths: list[Path], overwrite: bool, looks_ours: Callable[[Path], bool] | None = None, what: str = ""
) -> None:
    """What atomic_file(s) would refuse at its start, checked up front (before the work that
    makes the outputs): a directory, an existing file without `overwrite`, or one that is not
    `what` pamae wrote."""
    for path in paths:
        _check_file_target(Path(path), overwrite, looks_ours, what)


@contextmanager
def atomic_files(
    paths: list[Path],
    overwrite: bool = False,
    looks_ours: Callable[[Path], bool] | None = None,
    what: str = "",
) -> Iterator[list[Path]]:
    """Yield temporary paths beside `paths` that replace them only if the block succeeds, all
    of them or none: outputs that belong together (a table and its companion). With
    `overwrite` and `looks_ours`, only files it recognizes (as `what`) are replaced. Without
    `overwrite` each file is published with a hard link, which fails if another writer has
    published it meanwhile, so two writers of one output cannot both succeed."""
    paths = [Path(p) for p in paths]
    with ExitStack() as stack:
        for path in sorted(paths):
            path.parent.mkdir(parents=True, exist_ok=True)
            stack.enter_context(output_lock(path))
        for path in paths:
            _check_file_target(path, overwrite, looks_ours, what)
            remove_stale_temporaries(path)
        temporaries = []
        try:
            for path in paths:
                handle, name = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
                os.close(handle)
                temporaries.append(Path(name))
            yield temporaries
            for tmp in temporaries:
                os.chmod(tmp, 0o666 & ~umask())  # mkstemp's 0600, as a plain open() would have made it
            _publish(list(zip(temporaries, paths, strict=True)), overwrite)
        finally:
            for tmp in temporaries:
                tmp.unlink(missing_ok=True)


def _publish(pairs: list[tuple[Path, Path]], overwrite: bool) -> None:
    """Move each temporary onto its output; if one fails, undo those already moved (the old
    files, kept aside as `.NAME.<random>` backups meanwhile, go back in place)."""
    done: list[tuple[Path, Path | None, bool]] = []  # (output, its backup, published)
    try:
        for tmp, path in pairs:
            backup = None
            if overwrite and path.exists() and len(pairs) > 1:
                handle, name = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
                os.close(handle)
                backup = Path(name)
                os.replace(path, backup)
            done.append((path, backup, False))
            if overwrite:
                os.replace(tmp, path)
            else:
                try:
                    os.link(tmp, path)
                except FileExistsError:
                    raise FileExistsError(
                        f"{path} was written by another process meanwhile; left as it is"
                    ) from None
            done[-1] = (path, backup, True)
    except BaseException:
        for path, backup, published in reversed(done):
            if backup is not None:
                os.replace(backup, path)
            elif published:
                path.unlink(missing_ok=True)
        raise
    for _, backup, _ in done:
        if backup is not None:
            backup.unlink(missing_ok=True)


@contextmanager
def atomic_file(
    path: Path,
    overwrite: bool = False,
    shared: bool = False,
    looks_ours: Callable[[Path], bool] | None = None,
    what: str = "",
) -> Iterator[Path]:
    """Yield a temporary path beside `path` that replaces it only if the block succeeds (see
    atomic_files). A `shared` writer takes no lock and removes no temporaries: several
    processes may write the same content at once."""
    if not shared:
        with atomic_files([path], overwrite, looks_ours, what) as (tmp,):
            yield tmp
        return
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; pass --overwrite to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(handle)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~umask())
        _publish([(tmp, path)], overwrite)
    finally:
        tmp.unlink(missing_ok=True)
