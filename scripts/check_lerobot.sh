#!/usr/bin/env bash
# Check that our demo stores load with the real lerobot (0.4.4) `LeRobotDataset(repo_id, root=...)`.
#
#   scripts/check_lerobot.sh [--train]
#
# Builds (once) a scratch venv outside the repo with lerobot 0.4.4, writes a fresh small raw
# store and a rendered one with the project venv's `pamae collect` / `pamae render`, and loads
# both offline. --train also runs lerobot's own `lerobot-train` (ACT, CPU, a few steps) on the
# rendered store. Environment: LEROBOT_VENV (scratch venv, default ${TMPDIR:-/tmp}/pamae-lerobot-venv),
# PAMAE_PYTHON (project interpreter, default .venv/bin/python), TASK (default drawer_cycle).
#
# Installation notes: lerobot 0.4.4 pins torch < 2.11, so it goes in with --no-deps beside
# torch 2.13.0 (a local CPU wheel) and its other requirements are listed here by hand. The only
# torchvision wheel for torch 2.13 (0.28.0) is a CUDA build whose C ops cannot load with CPU
# torch; a startup shim in the scratch venv declares the two op names its import needs
# (torchvision's Python code, its transforms and models, works; its C ops such as nms do not).
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
venv=${LEROBOT_VENV:-${TMPDIR:-/tmp}/pamae-lerobot-venv}
pamae_python=${PAMAE_PYTHON:-$repo/.venv/bin/python}
task=${TASK:-drawer_cycle}
train=0
[[ "${1:-}" == "--train" ]] && train=1
base_python=$("$pamae_python" -c 'import sys; print(sys.base_prefix)')/bin/python3

if [[ ! -f "$venv/.complete" ]]; then
    echo "== building the scratch venv $venv"
    rm -rf "$venv"
    "$base_python" -m venv "$venv"
    install() { # pip's notes on lerobot's pins (torch<2.11 ...) go to the log, failures to the screen
        "$venv/bin/pip" install --quiet --disable-pip-version-check "$@" >>"$venv/install.log" 2>&1 ||
            { tail -n 30 "$venv/install.log"; exit 1; }
    }
    install torch==2.13.0
    install --no-deps lerobot==0.4.4 torchvision==0.28.0
    install "datasets>=4.0.0,<5.0.0" "huggingface-hub>=0.34.2,<0.36.0" "accelerate>=1.10.0,<2.0.0" \
        "diffusers>=0.27.2,<0.36.0" "einops>=0.8.0,<0.9.0" "opencv-python-headless>=4.9.0,<4.13.0" \
        "av>=15.0.0,<16.0.0" "jsonlines>=4.0.0,<5.0.0" "packaging>=24.2,<26.0" "draccus==0.10.0" \
        "gymnasium>=1.1.1,<2.0.0" "deepdiff>=7.0.1,<9.0.0" "imageio[ffmpeg]>=2.34.0,<3.0.0" \
        "termcolor>=2.4.0,<4.0.0" "setuptools>=71.0.0,<81.0.0" "wandb>=0.24.0,<0.25.0" \
        "pyserial>=3.5,<4.0" pillow
    site=$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
    cat >"$site/_torchvision_cpu_shim.py" <<'EOF'
"""Let the CUDA torchvision wheel import beside CPU-only torch (scripts/check_lerobot.sh)."""
import importlib.util
import os

spec = importlib.util.find_spec("torchvision")
if spec is not None:
    import torch

    try:
        torch.ops.load_library(os.path.join(spec.submodule_search_locations[0], "_C.so"))
    except (OSError, RuntimeError):
        _lib = torch.library.Library("torchvision", "DEF")
        _lib.define("nms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
        _lib.define("qnms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
EOF
    echo "import _torchvision_cpu_shim" >"$site/_torchvision_cpu_shim.pth"
    touch "$venv/.complete"
fi
"$venv/bin/python" -c 'import importlib.metadata as m; print("scratch venv:", *(f"{p} {m.version(p)}" for p in ("lerobot", "torch", "torchvision", "datasets")))'

work=$(mktemp -d "${TMPDIR:-/tmp}/pamae-lerobot-check.XXXXXX")
trap 'rm -rf "$work"' EXIT
echo "== writing stores under $work"
"$pamae_python" -m pamae.cli collect --task "$task" --episodes 2 --seed 0 --out "$work/demos/$task"
"$pamae_python" -m pamae.cli render --demos "$work/demos/$task" --out "$work/rendered/$task" --size 32

echo "== loading them with lerobot"
export HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 HF_HOME="$work/hf"
"$venv/bin/python" - "$task" "$work/demos/$task" "$work/rendered/$task" <<'EOF'
import json
import sys
from pathlib import Path

import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

task, raw, rendered = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3])
for kind, root in (("raw", raw), ("rendered", rendered)):
    dataset = LeRobotDataset(repo_id=f"local/{task}", root=root)
    info = json.loads((root / "meta/info.json").read_text())
    item = dataset[len(dataset) - 1]
    print(f"{kind}: {dataset.num_episodes} episodes, {len(dataset)} frames, cameras {dataset.meta.camera_keys}")
    print(f"  item keys: {sorted(item)}")
    print(f"  item['task'] = {item['task']!r}")
    assert len(dataset) == info["total_frames"] and dataset.num_episodes == 2
    assert item["action"].shape == (7,) and item["observation.state"].dtype == torch.float32
    episodes = dataset.meta.episodes
    for index in (0, len(dataset) - 1):  # first and last episode: their own instruction
        got = dataset[index]
        episode = episodes[int(got["episode_index"])]
        assert got["task"] == episode["tasks"][0] == episode["instruction"], "task is not the instruction"
    print(f"  {len(dataset.meta.tasks)} task(s) in meta/tasks.parquet, item['task'] is each episode's instruction")
    for key in dataset.meta.camera_keys:
        image = item[key]
        assert isinstance(image, torch.Tensor) and image.shape == (3, 32, 32), (key, image.shape)
        assert image.dtype == torch.float32 and 0 <= image.min() <= image.max() <= 1
        print(f"  {key}: {tuple(image.shape)} {image.dtype} in [{image.min():.2f}, {image.max():.2f}]")
    assert (kind == "rendered") == bool(dataset.meta.camera_keys)
    window = LeRobotDataset(repo_id=f"local/{task}", root=root, delta_timestamps={"action": [0, 0.05, 0.1]})
    assert window[0]["action"].shape == (3, 7) and "action_is_pad" in window[0]
print("lerobot loads both stores")
EOF

if [[ $train == 1 ]]; then
    echo "== lerobot-train (ACT, CPU, 2 steps) on the rendered store"
    "$venv/bin/lerobot-train" --dataset.repo_id="local/$task" --dataset.root="$work/rendered/$task" \
        --policy.type=act --policy.device=cpu --policy.push_to_hub=false \
        --policy.pretrained_backbone_weights=null --policy.chunk_size=10 --policy.n_action_steps=10 \
        --batch_size=2 --steps=2 --log_freq=1 --save_freq=2 --num_workers=0 --eval_freq=0 \
        --wandb.enable=false --output_dir="$work/act" >"$work/act.log" 2>&1 ||
        { tail -n 40 "$work/act.log"; exit 1; }
    grep -o "step:[0-9]* .*loss:[0-9.]*" "$work/act.log"
    model="$work/act/checkpoints/000002/pretrained_model"
    "$venv/bin/python" -c 'import json, sys; c = json.load(open(sys.argv[1]))
print("ACT inputs:", {k: v["shape"] for k, v in c["input_features"].items()})
print("ACT outputs:", {k: v["shape"] for k, v in c["output_features"].items()})' "$model/config.json"
    ls "$model"
    echo "lerobot-train ran"
fi
