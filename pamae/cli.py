"""The `pamae` command: one subcommand per workflow step, so every step runs without Snakemake.

Each step lives in its own module exposing `add_arguments(parser)` and `run(args)`; the module
is imported only when its subcommand runs, so `pamae label` does not pay for importing torch.
Every step takes `--config FILE --scale NAME` and reads its settings from that config
(pamae.common.settings.add_config_arguments / step_config); its other flags are the job's own (task,
method, seed, paths) or override one setting each.

A step started by Snakemake stops when Snakemake is gone (killed, say, with kill -9), instead
of running on unseen for hours: it watches its Snakemake ancestor through a pidfd (Linux) and
interrupts itself when that process ends (SIGINT: a KeyboardInterrupt, temporaries cleaned up;
SIGKILL if it has not ended STOP_GRACE_S later). Not prctl(PR_SET_PDEATHSIG): that watches
the direct parent, which under Snakemake is the job's shell, and that shell outlives a killed
Snakemake. A step started any other way is left alone (it may be meant to outlive its shell).
"""

from __future__ import annotations

import argparse
import importlib
import os
import select
import signal
import sys
import threading
import time
import traceback
from pathlib import Path

COMMANDS: dict[str, tuple[str, str]] = {
    "collect": ("pamae.data.collect", "run a task's scripted expert and store successful demos"),
    "render": ("pamae.data.render", "render camera images for every frame of a demo store"),
    "label": ("pamae.data.labels", "rule-based phase labels for a demo store"),
    "env-state": ("pamae.data.env_state", "privileged object state of every frame (diagnostics only)"),
    "layouts": (
        "pamae.data.layouts",
        "a task's first frames on many seeds, with the named things' positions",
    ),
    "data-summary": ("pamae.data.demo_summary", "per-task table of demos and phase labels"),
    "contact-sheet": ("pamae.data.contact_sheet", "figure of key frames of one demo per task"),
    "check-expert": ("pamae.tasks.check", "measure a scripted expert's success rate over seeds"),
    "train": ("pamae.training.train", "pretrain a backbone or fine-tune a method"),
    "eval": ("pamae.evaluation.eval", "seeded closed-loop rollouts of a trained policy on one task"),
    "reference": (
        "pamae.evaluation.references",
        "scripted expert or blind demo replay on the methods' trial states",
    ),
    "video": (
        "pamae.evaluation.video",
        "MP4 of one evaluation trial, replayed exactly, with phase and expert labels",
    ),
    "method-summary": (
        "pamae.reporting.method_summary",
        "one method's success per task with Wilson intervals",
    ),
    "figures": ("pamae.reporting.figures", "success, expert-usage and training-curve figures"),
    "report": ("pamae.reporting.report", "tables, routing analysis and the comparison with the paper"),
    "validation-report": (
        "pamae.reporting.validation_report",
        "held-out validation L_fm per method and task",
    ),
    "competence": ("pamae.reporting.competence", "PAMAE(pi0) - pi0 at several fine-tuning budgets"),
}

# errors a user can fix from the message alone: print it, no traceback
USER_ERRORS = (ValueError, FileExistsError, FileNotFoundError, KeyError)
STOP_GRACE_S = 30.0  # after Snakemake is gone: time to end cleanly before SIGKILL


def snakemake_ancestor() -> int | None:
    """The pid of the nearest ancestor process that is Snakemake (its program or script is
    named `snakemake`), read from /proc; None if there is none (or no /proc)."""
    pid = os.getppid()
    while pid > 1:
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[:3]  # python -m snakemake
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            return None
        if any(os.path.basename(arg.decode(errors="replace")) == "snakemake" for arg in argv):
            return pid
        pid = int(stat.rsplit(")", 1)[1].split()[1])  # the field after the state: ppid
    return None


def stop_with_snakemake(grace_s: float = STOP_GRACE_S) -> int | None:
    """Under Snakemake on Linux, start a daemon thread that interrupts this process when the
    Snakemake ancestor ends; returns that ancestor's pid (None: nothing to watch)."""
    pid = snakemake_ancestor() if hasattr(os, "pidfd_open") else None
    if pid is None:
        return None
    try:
        fd = os.pidfd_open(pid)
    except OSError:  # gone already, or no pidfd support in this kernel
        return None
    in_main_thread = threading.current_thread() is threading.main_thread()
    if in_main_thread and signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        # started from a background shell (`nohup snakemake ... &`), the job inherits SIGINT
        # ignored, and the watcher's interrupt would not land: only the SIGKILL after grace_s
        signal.signal(signal.SIGINT, signal.default_int_handler)

    def watch() -> None:
        select.select([fd], [], [])  # a pidfd turns readable when its process ends
        print(f"pamae: Snakemake (pid {pid}) is gone; stopping this job", file=sys.stderr, flush=True)
        # SIGINT to the main thread: a KeyboardInterrupt there, also out of a blocking call
        signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)
        time.sleep(grace_s)
        os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=watch, name="stop-with-snakemake", daemon=True).start()
    return pid


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pamae", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    if argv is None:  # the `pamae` command itself, not a call from Python
        stop_with_snakemake()
    argv = list(sys.argv[1:] if argv is None else argv)
    top = build_parser()
    if not argv or argv[0] not in COMMANDS:
        top.parse_args(argv[:1] or ["--help"])
        return 2
    name, rest = argv[0], argv[1:]
    module = importlib.import_module(COMMANDS[name][0])
    parser = argparse.ArgumentParser(prog=f"pamae {name}", description=COMMANDS[name][1])
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    try:
        module.run(args)
    except USER_ERRORS as err:
        message = err
        if isinstance(err, KeyError) and err.args:  # str(KeyError) quotes its message
            key = str(err.args[0])
            where = traceback.extract_tb(err.__traceback__)[-1]
            message = key if " " in key else f"missing key {key!r} (read at {where.filename}:{where.lineno})"
        print(f"pamae {name}: error: {message}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
