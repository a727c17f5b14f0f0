"""Does a grounded backbone know where the named object is in layouts it never saw? (docs/protocol.md,
"Teaching the binding"; a study record, not part of the suite.)

    python docs/studies/tc_grounding_probe.py POLICY STORE ENV_STATE

STORE: a rendered Table-Cleaning store of episodes that training never saw, ENV_STATE its
`pamae env-state` file. For the first frame of each episode (the arm has not moved: the choice of
object is all there is) and for all frames:
- a grounding head (pi0_grounded): its error locating the instruction's object and bin (cm), and
  how often the object it points at (the nearest of the four to its prediction) is the named one;
- a pointing head (pi0_pointing): for each of the four objects, asked by name, how often the
  nearest object to its prediction is that object (chance: 1 in 4), and its median error.
"""

import sys
from pathlib import Path

import numpy as np
import torch

from pamae.data.dataset import DemoData, FrameDataset
from pamae.models.checkpoint import load_checkpoint, model_from_checkpoint

BATCH = 256
OBJECTS = 4  # Table-Cleaning's objects come first in its env state and pointing targets, then 2 bins


def predictions(model, normalizer, dataset: FrameDataset, data: DemoData) -> dict[str, np.ndarray]:
    """Each head's predictions (metres) for every frame of the store."""
    out: dict[str, list] = {"grounding": [], "pointing": []}
    backbone = model.backbone
    with torch.no_grad():
        for start in range(0, data.num_frames, BATCH):
            batch = dataset.frames(torch.arange(start, min(start + BATCH, data.num_frames)))
            state = normalizer.normalize("state", batch["state"])
            context, mask = model.encode(batch["images"], batch["tokens"], state, None)
            if backbone.grounding is not None:
                out["grounding"].append(backbone.grounding.locate(context, mask))
            if backbone.pointing is not None:
                names, _ = backbone.name_embeddings(batch["pointing_tokens"])
                head = backbone.pointing
                out["pointing"].append(head(context, mask, names) * head.target_std + head.target_mean)
    return {key: torch.cat(parts).numpy() for key, parts in out.items() if parts}


def main() -> None:
    torch.set_num_threads(1)
    checkpoint = load_checkpoint(Path(sys.argv[1]))
    model, normalizer, tokenizer = model_from_checkpoint(checkpoint)
    model.eval()
    store, env_state = Path(sys.argv[2]), Path(sys.argv[3])
    data = DemoData([store], load_images=True, env_state_files=[env_state])
    dataset = FrameDataset(data, tokenizer, model.cfg.horizon, model.cfg.max_tokens, float(checkpoint["t95"]))
    predicted = predictions(model, normalizer, dataset, data)
    if not predicted:
        raise SystemExit(f"{sys.argv[1]}: backbone {model.method.backbone!r} has neither head")
    items = data.env_state.numpy()[:, : OBJECTS * 7].reshape(-1, OBJECTS, 7)[:, :, :3]
    named = data.env_state.numpy()[:, 42:46].argmax(1)
    first, every = data.episode_start.numpy(), np.arange(data.num_frames)
    if "grounding" in predicted:
        guess, target = predicted["grounding"], data.grounding.numpy()
        pointed = np.linalg.norm(items - guess[:, None, :3], axis=2).argmin(1)
        object_cm = 100 * np.linalg.norm(guess[:, :3] - target[:, :3], axis=1)
        bin_cm = 100 * np.linalg.norm(guess[:, 3:] - target[:, 3:], axis=1)
        for name, rows in (("first frames", first), ("all frames", every)):
            print(
                f"grounding, {name} ({len(rows)}): named object within {np.median(object_cm[rows]):.1f} cm "
                f"(median), named bin within {np.median(bin_cm[rows]):.1f} cm; points at the named "
                f"object in {int((pointed[rows] == named[rows]).sum())} of {len(rows)}"
            )
    if "pointing" in predicted:
        guess = predicted["pointing"][:, :OBJECTS]  # (N, 4, 3): asked for object j
        gaps = np.linalg.norm(guess[:, :, None, :] - items[:, None, :, :], axis=3)  # (N, asked, actual)
        right = gaps.argmin(2) == np.arange(OBJECTS)[None, :]
        error_cm = 100 * gaps[:, np.arange(OBJECTS), np.arange(OBJECTS)]
        for name, rows in (("first frames", first), ("all frames", every)):
            median = np.median(error_cm[rows])
            print(
                f"pointing, {name} ({len(rows)} x {OBJECTS} objects): right object in "
                f"{int(right[rows].sum())} of {right[rows].size}, median error {median:.1f} cm; "
                f"the instruction's object: right in {int(right[rows, named[rows]].sum())} of {len(rows)}"
            )


if __name__ == "__main__":
    main()
