"""`pamae video`: an MP4 of one evaluation trial, replayed exactly as `pamae eval` ran it.

A trial is a pure function of its trial seed (the env seed of `pamae eval`): the scene, the
policy's flow noise and a control's action noise are all keyed by it (pamae.evaluation.engine.Trial). The
replay runs that trial through `pamae.evaluation.engine.run_episodes` itself, alone (results do not depend
on the batch), with the policy observing at its own image size; a step hook records the sim
state after the reset and after every executed step. The frames are then rendered from those
states at videos.size by a separate env rebuilt from the trial's MJCF, as `pamae render` does,
so the video size never touches the trial. Frames: steps + 1 (the initial state, then the state
after each executed action), played at videos.fps (20 = the control rate, real time). The trial
runs with the settings `pamae eval` reads (E, time limit, randomization, thresholds, a control's
action noise), from the same config and scale; each flag of SETTINGS overrides one.

Each frame: agentview | wrist side by side, and a band below with the step, the post-hoc phase
label of that step (the labeler of `pamae eval`'s routing table, on the replayed trajectory),
the dominant expert of the chunk being executed (argmax of its flow-averaged router weights,
as in the routing table; "-" for dense methods), g_t with a bar, a phase timeline, and the
caption: method, task, training seed, trial seed and the replay's outcome beside the
evaluation's. Given the evaluation tables (--episodes), the replay is compared with the
recorded episode (success and steps) and, when the routing table sits beside it
(X.routing.parquet), chunk by chunk; the result is `replay_matches` in the sidecar JSON (and
in red on the frames when false). The video shows what the replay did, never the record.

    pamae video --policy model.pt --episodes eval/x.parquet ... --trial-seed 1000003 --out v.mp4
    pamae video --policy s0.pt s1.pt --episodes s0.parquet s1.parquet ... --pick --out-dir DIR

--pick writes DIR/success.mp4 and DIR/failure.mp4, the first successful and the first failed
trial by trial seed over the tables, each with its .json, and DIR/index.csv (one row per
outcome; `file` empty where no trial had that outcome).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

import pamae.evaluation.eval as ev
from pamae.common.atomic import atomic_file
from pamae.common.heap import frozen_heap
from pamae.common.settings import Setting, add_config_arguments, step_config
from pamae.common.table_digest import read_verified
from pamae.data.labels import THRESHOLDS
from pamae.evaluation.engine import ChunkPolicy, EpisodeLog
from pamae.evaluation.overlay import Overlay, write_mp4
from pamae.evaluation.replay import INDEX_COLUMNS, Replay, render_states, replay_trial
from pamae.tasks import get_task


def outcome_text(log: EpisodeLog) -> str:
    if log.success:
        return f"success at step {log.steps}"
    if log.failure:
        return f"failure at step {log.steps} ({log.failure.split(' | ')[0]})"
    return f"failure (time limit, {log.steps} steps)"


def compare(replay: Replay, record: pd.Series | None, routing: pd.DataFrame | None) -> dict:
    """replay_matches: the replay's success and steps (and, with routing, every chunk) equal the record's."""
    if record is None:
        return {"eval_success": None, "eval_steps": None, "routing_matches": None, "replay_matches": None}
    matches = bool(record["success"]) == replay.log.success and int(record["steps"]) == replay.log.steps
    routing_matches = None
    if routing is not None and "env_seed" in routing:  # a table of no chunks has no columns
        recorded = routing[routing["env_seed"] == int(record["env_seed"])].sort_values("chunk")
        routing_matches = len(recorded) == len(replay.chunks)
        for column in ("start_step", "dominant_expert", "phase"):
            routing_matches = routing_matches and recorded[column].tolist() == replay.chunks[column].tolist()
        if routing_matches and recorded["weights"].notna().any():
            routing_matches = all(
                np.array_equal(np.asarray(a, dtype=np.float32), np.asarray(b, dtype=np.float32))
                for a, b in zip(recorded["weights"], replay.chunks["weights"], strict=True)
            )
        matches = matches and routing_matches
    return {
        "eval_success": bool(record["success"]),
        "eval_steps": int(record["steps"]),
        "routing_matches": routing_matches,
        "replay_matches": bool(matches),
    }


@frozen_heap()
def make_video(
    policy: ChunkPolicy,
    method: str,
    task_id: str,
    trial_seed: int,
    out: Path,
    execute: int,
    thresholds: dict,
    size: int,
    fps: float,
    max_steps: int | None,
    randomization: float,
    action_noise: float = 0.0,
    record: pd.Series | None = None,
    routing: pd.DataFrame | None = None,
) -> dict:
    """Replay one trial, write its MP4 to `out` and its description to out.json; return that.

    The description holds no wall-clock field, so a rerun rewrites it byte for byte; the replay's
    and the video's seconds go to stderr (the job's log). The heap alive at the start stays out
    of garbage collection meanwhile (`pamae.common.heap.frozen_heap`: robosuite runs a full collection
    for every sim it frees, here two per video).
    """
    if size < 16:
        raise ValueError(f"--size must be at least 16 pixels, got {size}")
    if not fps > 0:
        raise ValueError(f"--fps must be positive, got {fps}")
    start = time.perf_counter()
    keys = None if record is None else {k: record[k] for k in ("task", "seed", "trial", "env_seed")}
    replay = replay_trial(
        policy, task_id, trial_seed, execute, thresholds, max_steps, randomization, action_noise, keys
    )
    info = {
        "method": method,
        "task": task_id,
        "seed": None if record is None else int(record["seed"]),
        "trial_seed": int(trial_seed),
        "replay_success": replay.log.success,
        "steps": replay.log.steps,
        "failure": replay.log.failure,
        **compare(replay, record, routing),
    }
    replayed = time.perf_counter()
    cameras = render_states(task_id, replay.recording, size, randomization)
    seed = "" if info["seed"] is None else f"training seed {info['seed']}, "
    caption = [(f"{method}, {task_id}", False), (f"{seed}trial seed {trial_seed}", False)]
    alarm = info["replay_matches"] is False
    caption.append((f"replay: {outcome_text(replay.log)}", alarm))
    if record is not None:
        recorded = f"eval: {'success' if info['eval_success'] else 'failure'} at step {info['eval_steps']}"
        caption.append((recorded + (" - MISMATCH" if alarm else ""), alarm))
    overlay = Overlay(2 * size, size, replay.phases, caption)
    starts = replay.chunks["start_step"].to_numpy() if len(replay.chunks) else np.zeros(1, dtype=int)
    experts = replay.chunks["dominant_expert"].to_numpy() if len(replay.chunks) else np.full(1, -1)
    frames = []
    for t, image in enumerate(cameras):
        step = min(t, len(replay.phases) - 1)
        chunk = max(int(np.searchsorted(starts, step, side="right")) - 1, 0)
        gripper = replay.recording.gripper[t]
        frames.append(overlay.frame(image, t, replay.log.steps, replay.phases[step], experts[chunk], gripper))
    write_mp4(frames, Path(out), fps)
    info.update(
        file=Path(out).name,
        frames=len(frames),
        fps=fps,
        width=int(frames[0].shape[1]),
        height=int(frames[0].shape[0]),
        bytes=Path(out).stat().st_size,
    )
    print(
        f"video {Path(out).name} ({task_id}, trial seed {trial_seed}): replay {replayed - start:.2f} s, "
        f"frames and MP4 {time.perf_counter() - replayed:.2f} s",
        file=sys.stderr,
    )
    with atomic_file(Path(out).with_suffix(".json"), overwrite=True) as tmp:
        tmp.write_text(json.dumps(info, indent=1) + "\n")
    return info


# ----- evaluation tables ----------------------------------------------------------------------
def read_tables(paths: list[Path], task_id: str, method: str) -> pd.DataFrame:
    """The episode rows of `pamae eval` tables, with `table` = the index of each row's file."""
    tables = []
    for index, path in enumerate(paths):
        if not Path(path).is_file():
            raise FileNotFoundError(f"evaluation table {path} does not exist")
        table = read_verified(path).to_pandas().assign(table=index)
        for column, wanted in (("task", task_id), ("method", method)):
            found = sorted(set(table[column])) if column in table else []
            if found and found != [wanted]:
                raise ValueError(f"{path} holds {column} {found}, not --{column} {wanted}")
        tables.append(table)
    return pd.concat(tables, ignore_index=True).sort_values("env_seed", kind="stable")


def routing_beside(path: Path) -> pd.DataFrame | None:
    """The routing table `pamae eval` writes beside an episodes table (X.routing.parquet), if any."""
    routing = Path(path).with_suffix(".routing.parquet")
    return read_verified(routing).to_pandas() if routing.is_file() else None


def check_record(record: pd.Series, action_noise: float, force_experts: list[int] | None) -> None:
    """The replay must run the trial as recorded: same action noise, same forced experts."""
    if "action_noise" in record and float(record["action_noise"]) != float(action_noise):
        raise ValueError(
            f"trial seed {record['env_seed']} was evaluated with --action-noise {record['action_noise']},"
            f" not {action_noise}"
        )
    forced = ",".join(map(str, force_experts or []))
    if "forced_experts" in record and str(record["forced_experts"]) != forced:
        raise ValueError(
            f"trial seed {record['env_seed']} was evaluated with --force-experts"
            f" {record['forced_experts'] or '(none)'!r}, not {forced or '(none)'!r}"
        )


def pick(table: pd.DataFrame) -> dict[str, pd.Series | None]:
    """The first successful and the first failed trial by trial seed (None where there is none)."""
    return {
        outcome: (rows.iloc[0] if len(rows) else None)
        for outcome, rows in (("success", table[table["success"]]), ("failure", table[~table["success"]]))
    }


# ----- command line ---------------------------------------------------------------------------
# the trial is run with the settings of `pamae eval` (each flag overrides one, as in eval)
SETTINGS = {
    **{flag: ev.SETTINGS[flag] for flag in ("--execute", "--max-steps", "--randomization", *THRESHOLDS)},
    "--size": Setting("videos.size", int, "video frame side per camera in pixels"),
    "--fps": Setting("videos.fps", float, "frames per second (20: real time)"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser, SETTINGS)
    parser.add_argument(
        "--policy", type=Path, nargs="+", required=True, help="checkpoint(s); one per --episodes table"
    )
    parser.add_argument("--method", required=True, help="method id (as in the evaluation tables)")
    parser.add_argument("--task", required=True, help="task id")
    parser.add_argument(
        "--episodes", type=Path, nargs="+", default=[], help="`pamae eval` tables to compare with / pick from"
    )
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--trial-seed", type=int, help="the trial's env seed (column env_seed of the tables)")
    which.add_argument("--pick", action="store_true", help="first success and first failure of the tables")
    parser.add_argument("--out", type=Path, help="MP4 to write (with --trial-seed)")
    parser.add_argument("--out-dir", type=Path, help="directory to write (with --pick)")
    ev.add_action_noise_argument(parser)
    parser.add_argument("--force-experts", type=ev.expert_ids, default=None, metavar="IDS", help="as in eval")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")


def run(args: argparse.Namespace) -> None:
    import torch

    from pamae.models.policy import load_policy

    torch.set_num_threads(args.threads)
    config, settings = step_config(args, SETTINGS)
    noise = ev.method_action_noise(config, args.method) if args.action_noise is None else args.action_noise
    get_task(args.task)
    if args.episodes and len(args.policy) != len(args.episodes):
        raise ValueError(
            f"give one --policy per --episodes table, got {len(args.policy)} and {len(args.episodes)}"
        )
    if not args.episodes and (args.pick or len(args.policy) > 1):
        raise ValueError("--pick and several --policy need the --episodes tables")
    if args.pick and args.out_dir is None or args.trial_seed is not None and args.out is None:
        raise ValueError("--trial-seed writes --out FILE.mp4, --pick writes --out-dir DIR")
    for path in args.policy:
        if not path.is_file():
            raise FileNotFoundError(f"policy checkpoint {path} does not exist")
    table = read_tables(args.episodes, args.task, args.method) if args.episodes else None
    thresholds = {key: settings[key] for key in ("delta_g", "delta_v", "delta_c")}

    def video(record: pd.Series | None, trial_seed: int, out: Path) -> dict:
        index = 0 if record is None else int(record["table"])
        if record is not None:
            check_record(record, noise, args.force_experts)
        policy = load_policy(args.policy[index], force_experts=args.force_experts)
        routing = None if record is None else routing_beside(args.episodes[index])
        return make_video(
            policy, args.method, args.task, trial_seed, out, settings["execute"], thresholds,
            settings["size"], settings["fps"], settings["max_steps"], settings["randomization"], noise,
            record, routing,
        )  # fmt: skip

    if not args.pick:
        record = None
        if table is not None:
            rows = table[table["env_seed"] == args.trial_seed]
            if not len(rows):
                seeds = table["env_seed"]
                raise ValueError(
                    f"trial seed {args.trial_seed} is not in {', '.join(map(str, args.episodes))}"
                    f" (their trial seeds: {seeds.min()}..{seeds.max()})"
                )
            record = rows.iloc[0]
        print(json.dumps(video(record, args.trial_seed, args.out)))
        return
    args.out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for outcome, record in pick(table).items():
        row = {"method": args.method, "task": args.task, "outcome": outcome}
        if record is None:
            seeds = ", ".join(map(str, sorted(set(table["seed"].astype(int)))))
            note = f"no {outcome} among the {len(table)} evaluated trials (training seeds {seeds})"
            rows.append({**row, "file": "", "note": note})
            continue
        info = video(record, int(record["env_seed"]), args.out_dir / f"{outcome}.mp4")
        note = "" if info["replay_matches"] else "the replay differs from the evaluation: see the .json"
        rows.append(
            {
                **row,
                **{k: info[k] for k in ("seed", "trial_seed", "file", "replay_success", "replay_matches")},
                "note": note,
            }
        )
    index = pd.DataFrame(rows, columns=INDEX_COLUMNS).astype({"seed": "Int64", "trial_seed": "Int64"})
    with atomic_file(args.out_dir / "index.csv", overwrite=True) as tmp:
        index.to_csv(tmp, index=False)
    print(index.to_string(index=False))
