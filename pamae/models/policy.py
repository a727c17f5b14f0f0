"""Inference API used by evaluation: `load_policy(ckpt) -> Policy`, `Policy.predict_chunk`.

    policy = load_policy("results/cpu/finetune/pamae_pi0/seed0/model.pt")
    policy.reset(seed=episode_seed)            # at every episode start (noise RNG, episode memory)
    actions, routing = policy.predict_chunk(obs, history)

obs: dict with
    "agentview", "wrist": uint8 (S, S, 3) upright RGB images, S = the training image size
    "state": (11,) float, robot state s_t as stored (eef pos, eef rotation 6-D, two finger joints)
    "instruction": str
history: dict describing the executed trajectory, from which phi_t is computed online:
    "t": int, the index of the current frame in the episode (0 at the first call)
    "prev_action": (7,) the action a_{t-1} executed last (ignored / may be None at t = 0)
    "prev_gripper": float g_{t-1} (ignored / may be None at t = 0)
    "gripper": optional float g_t; computed from obs["state"] when absent
Returns:
    actions: np.ndarray (H, 7) float32, unnormalized and clipped to the action range [-1, 1];
        execute the first E and re-plan
    routing: None for non-PAMAE methods; for PAMAE a dict of numpy arrays over the N flow steps
        "weights" (N, M)  renormalized top-k weights pi~ that mixed the experts
        "probs"   (N, M)  full router softmax pi
        "topk"    (N, k)  selected expert ids
        "tau"     (N,)    flow time of each step
    The dominant expert of a chunk is argmax(routing["weights"].mean(0)).
No phase labels are used at inference. ProgressVLA remembers h_0 from the t = 0 call.
The raw phi_t computed here is standardized inside the model (VLA.condition), as in training.

Diagnostic: `load_policy(ckpt, force_experts=[4, 5])` routes every flow step of a PAMAE policy
to those experts (router weights renormalized over them) instead of its top-k; "topk" then
holds the forced ids.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from pamae.models.backbone import pool_context
from pamae.models.checkpoint import CheckpointError, load_checkpoint, model_from_checkpoint
from pamae.models.config import ACTION_DIM
from pamae.models.pamae import PamaeExpert
from pamae.models.phase import gripper_opening, phi_step


class Policy:
    needs_images = True

    def __init__(self, checkpoint: dict, source: str = "checkpoint", force_experts: list[int] | None = None):
        if checkpoint.get("stage") not in ("pretrain", "finetune"):
            raise CheckpointError(f"{source}: unknown training stage {checkpoint.get('stage')!r}")
        self.model, self.normalizer, self.tokenizer = model_from_checkpoint(checkpoint)
        self.method = self.model.method
        if force_experts is not None:
            if not isinstance(self.model.action, PamaeExpert):
                raise ValueError(
                    f"{source}: force_experts needs a PAMAE policy; method {self.method.name} "
                    f"is kind {self.method.kind!r}, which has no experts"
                )
            try:
                self.model.action.force_experts(force_experts)
            except ValueError as err:
                raise ValueError(f"{source}: method {self.method.name}: {err}") from None
        self.t95 = float(checkpoint["t95"])
        self.image_size = int(checkpoint["image_size"])
        self.horizon = self.model.cfg.horizon
        self.flow_steps = self.model.cfg.flow_steps
        self.generator = torch.Generator().manual_seed(0)
        self._pooled_first: torch.Tensor | None = None

    def reset(self, seed: int = 0) -> None:
        """Start an episode: reseed the flow noise and forget episode memory."""
        self.generator = torch.Generator().manual_seed(int(seed))
        self._pooled_first = None

    def _phi(self, obs: dict, history: dict) -> torch.Tensor:
        t = int(history["t"])
        g = float(history["gripper"]) if history.get("gripper") is not None else gripper_opening(obs["state"])
        if t == 0:
            return torch.from_numpy(phi_step(0, g, g, np.zeros(ACTION_DIM), self.t95))
        g_prev, a_prev = history.get("prev_gripper"), history.get("prev_action")
        if g_prev is None or a_prev is None:
            raise ValueError(f"history at t={t} needs 'prev_gripper' and 'prev_action'")
        return torch.from_numpy(phi_step(t, g, float(g_prev), np.asarray(a_prev), self.t95))

    def _images(self, obs: dict) -> torch.Tensor:
        images = []
        for key in ("agentview", "wrist"):
            image = np.asarray(obs[key])
            if image.shape != (self.image_size, self.image_size, 3) or image.dtype != np.uint8:
                raise ValueError(
                    f"obs[{key!r}] must be uint8 ({self.image_size}, {self.image_size}, 3), "
                    f"got {image.dtype} {image.shape}"
                )
            images.append(torch.from_numpy(np.ascontiguousarray(image)))
        return torch.stack(images)[None]

    def predict_chunk(self, obs: dict, history: dict) -> tuple[np.ndarray, dict | None]:
        # inference_mode skips autograd's bookkeeping entirely (14% faster per chunk); only
        # ProgressVLA, whose guidance differentiates progress at sampling, keeps plain no_grad.
        mode = torch.no_grad() if self.method.kind == "progress" else torch.inference_mode()
        with mode:
            return self._predict_chunk(obs, history)

    def _predict_chunk(self, obs: dict, history: dict) -> tuple[np.ndarray, dict | None]:
        state = self.normalizer.normalize(
            "state", torch.as_tensor(np.asarray(obs["state"]), dtype=torch.float32)[None]
        )
        tokens = self.tokenizer.encode(obs["instruction"], self.model.cfg.max_tokens)[None]
        context, mask = self.model.encode(self._images(obs), tokens, state)
        cond = self.model.condition(context, mask, state, self._phi(obs, history)[None])
        pooled_first = None
        if self.method.kind == "progress":
            if int(history["t"]) == 0:
                self._pooled_first = pool_context(context, mask)
            if self._pooled_first is None:
                raise ValueError(
                    "ProgressVLA needs the t = 0 observation first; call reset() and start at t = 0"
                )
            pooled_first = self._pooled_first
        noise = torch.randn((1, self.horizon, ACTION_DIM), generator=self.generator)
        chunk, outputs = self.model.sample(cond, noise, self.flow_steps, pooled_first)
        actions = self.normalizer.unnormalize("action", chunk)[0].clamp(-1.0, 1.0).numpy().astype(np.float32)
        if outputs[0].pi is None:
            return actions, None
        routing = {
            "weights": torch.cat([o.pi_sparse for o in outputs]).numpy(),
            "probs": torch.cat([o.pi for o in outputs]).numpy(),
            "topk": torch.cat([o.topk for o in outputs]).numpy(),
            "tau": np.array([1.0 - i / self.flow_steps for i in range(self.flow_steps)], dtype=np.float32),
        }
        return actions, routing


def load_policy(checkpoint_path: str | Path, force_experts: list[int] | None = None) -> Policy:
    """A ready-to-run policy from a training checkpoint (pretrain or fine-tune); `force_experts`
    (PAMAE only) replaces the top-k by those expert ids (a diagnostic)."""
    return Policy(load_checkpoint(Path(checkpoint_path)), str(checkpoint_path), force_experts)
