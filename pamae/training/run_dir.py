"""The run directory of `pamae train`: what makes two invocations the same run (settings recorded
in every checkpoint), where a run writes (OUT, or a work dir moved to OUT when complete), and
what --resume / --overwrite may do with an existing one.

A run holds OUT's lock (and its --work-dir's) from start to end (pamae.common.atomic.output_lock): a
second `pamae train` of the same OUT is refused, naming the holder's pid, before it removes or
stages anything. An --overwrite of an existing OUT without --work-dir stages the new run in
`.OUT.partial-<pid>-<random>` beside OUT, its own; the staging directory a killed writer left
is adopted (renamed to the new writer's name), so the rerun still resumes its last.pt.
"""

from __future__ import annotations

import argparse
import functools
import glob
import hashlib
import json
import os
import secrets
import shutil
import sys
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

from pamae.common.atomic import output_lock
from pamae.common.code_inputs import code_inputs
from pamae.data.dataset import store_fingerprint
from pamae.models.checkpoint import load_checkpoint
from pamae.models.methods import MethodConfig
from pamae.models.model_config import ModelConfig


def plain(value):
    """Paths (also inside lists) as strings, for the YAML dump."""
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    return str(value) if isinstance(value, Path) else value


def file_digest(path: Path) -> str:
    with Path(path).open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()[:16]


@functools.cache
def code_digest() -> str:
    """Hash of the sources `pamae train` runs: a resume must not mix two versions of the code."""
    digest = hashlib.sha256()
    for path in code_inputs("pamae.training.train"):
        digest.update(Path(path).read_bytes())
    return digest.hexdigest()[:16]


def digests(value: Path | list[Path]) -> str | list[str]:
    """file_digest of one file, or of each of several."""
    return [file_digest(p) for p in value] if isinstance(value, list) else file_digest(value)


OPTIONAL_FILES = ("init_backbone", "layouts")  # recorded only when given: other runs' settings stay


def run_settings(
    args: argparse.Namespace, scale: str, method: MethodConfig, cfg: ModelConfig, train: dict
) -> dict:
    """What makes two invocations the same run (the device and process count do not)."""
    return {
        "stage": args.stage,
        "method": method.to_dict(),
        "seed": args.seed,
        "scale": scale,
        "model": cfg.to_dict(),
        "train": {k: v for k, v in train.items() if k not in ("pretrain", "finetune")},
        "demos": [store_fingerprint(root) for root in args.demos],
        "labels": [file_digest(path) for path in args.labels or []],
        # only when given, so the settings of every other run stay as they were
        **(
            {"env_state": [file_digest(p) for p in args.env_state]}
            if getattr(args, "env_state", None)
            else {}
        ),
        "init": file_digest(args.init) if args.init else "",
        **{key: digests(getattr(args, key)) for key in OPTIONAL_FILES if getattr(args, key, None)},
        "live_context": bool(args.live_context),
        "code": code_digest(),
    }


def flat(settings: dict, prefix: str = "") -> dict:
    """Nested settings as dotted keys (`train.lr`), for naming what differs."""
    out = {}
    for key, value in settings.items():
        if isinstance(value, dict):
            out.update(flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = json.dumps(value, sort_keys=True, default=str)
    return out


def changed_settings(recorded: dict | None, current: dict) -> list[str]:
    """Dotted keys whose values differ between a checkpoint's settings and this run's."""
    if recorded is None:
        return ["<no settings recorded: written by an older pamae>"]
    a, b = flat(recorded), flat(current)
    return [key for key in sorted(set(a) | set(b)) if a.get(key) != b.get(key)]


def resume_point(out: Path) -> Path | None:
    """The checkpoint a --resume of OUT starts from: model.pt (complete), last.pt or none."""
    for name in ("model.pt", "last.pt"):
        if (out / name).exists():
            return out / name
    return None


def is_training_run(path: Path) -> bool:
    """A directory `pamae train` wrote (what --overwrite may replace)."""
    return any((Path(path) / name).exists() for name in ("last.pt", "model.pt", "losses.csv"))


@contextmanager
def run_locks(args: argparse.Namespace) -> Iterator[None]:
    """Hold the locks of OUT and of --work-dir for the whole run (the main process only)."""
    with ExitStack() as stack:
        for path in (args.out, args.work_dir):
            if path is not None:
                stack.enter_context(output_lock(path))
        yield


def staging_dirs(out: Path) -> list[Path]:
    """The staging directories of --overwrite runs of OUT beside it, oldest first (also the
    `.OUT.partial` of an older pamae)."""
    found = [p for p in out.parent.glob(f".{glob.escape(out.name)}.partial*") if p.is_dir()]
    return sorted(found, key=lambda p: (p.stat().st_mtime_ns, p.name))


def claim_staging_dir(out: Path) -> Path:
    """This writer's own staging directory for an --overwrite of OUT (it holds OUT's lock, so
    any staging directory already there was left by a killed writer): the newest one is adopted
    under this writer's name (resumed by prepare_work_dir if its settings match), the others go."""
    mine = out.parent / f".{out.name}.partial-{os.getpid()}-{secrets.token_hex(4)}"
    *older, newest = staging_dirs(out) or [None]
    for stale in older:
        shutil.rmtree(stale)
    if newest is not None:
        os.replace(newest, mine)
    return mine


def work_dir_of(args: argparse.Namespace, main: bool = True) -> Path | None:
    """Where the run is written before it is moved to OUT: --work-dir, or for an --overwrite of
    an existing OUT a staging directory beside it, so OUT stays as it is until the new run is
    complete. The main process claims the staging directory (holding OUT's lock); the others
    (torchrun) find it once the main process has prepared it."""
    if args.work_dir is not None:
        if args.work_dir.resolve() == args.out.resolve():
            raise ValueError(f"--work-dir {args.work_dir} is --out itself; give a separate directory")
        return args.work_dir
    if args.overwrite and not args.resume and args.out.exists():
        if main:
            return claim_staging_dir(args.out)
        found = staging_dirs(args.out)
        if len(found) != 1:
            raise RuntimeError(f"expected one staging directory of {args.out}, found {found}")
        return found[0]
    return None


def prepare_work_dir(args: argparse.Namespace, work: Path, settings: dict) -> Path | None:
    """Refuse an existing OUT unless --overwrite/--resume; resume the work dir's last.pt when
    its settings match this run's, else start it over. Returns the checkpoint."""
    out = args.out
    if args.resume and (out / "model.pt").exists():
        print(f"{out}/model.pt exists: the run is complete, nothing to resume", file=sys.stderr)
        return out / "model.pt"
    if out.exists() and not args.overwrite:
        raise FileExistsError(f"{out} already exists; pass --resume to keep it or --overwrite to replace it")
    if (work / "last.pt").exists():
        changed = changed_settings(load_checkpoint(work / "last.pt").get("settings"), settings)
        if not changed:
            return work / "last.pt"
        print(
            f"{work}: not resumed, its settings differ in {', '.join(changed)}; starting over",
            file=sys.stderr,
        )
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    return None


def finish_work_dir(work: Path, out: Path) -> None:
    """Move the complete run from the work dir to OUT (replacing an OUT that --overwrite allowed)."""
    if out.exists():
        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    os.replace(work, out)


def prepare_out(args: argparse.Namespace) -> Path | None:
    """Refuse an existing OUT unless --resume/--overwrite; returns the checkpoint to resume from."""
    out = args.out
    if out.exists():
        if args.resume:
            if (out / "model.pt").exists():
                print(f"{out}/model.pt exists: the run is complete, nothing to resume", file=sys.stderr)
            return resume_point(out)
        raise FileExistsError(
            f"{out} already exists; pass --resume to continue it or --overwrite to replace it"
        )
    out.mkdir(parents=True)
    return None
