"""Inference API used by evaluation: `load_policy(ckpt) -> Policy`, `Policy.predict_chunk`.

    policy = load_policy("results/cpu/finetune/pamae_pi0/seed0/model.pt")
    policy.reset(seed=episode_seed)            # at every episode start (noise RNG, episode memory)
    actions, routing = policy.predict_chunk(obs, history)

    # several episodes in lockstep, one model call per re-plan (pamae.evaluation.eval does this)
    episodes = [policy.new_episode(seed) for seed in episode_seeds]
    chunks = policy.predict_chunks([obs_1, obs_2], [history_1, history_2], episodes[:2])

obs: dict with
    "agentview", "wrist": uint8 (S, S, 3) upright RGB images, S = the training image size
    "state": (11,) float, robot state s_t as stored (eef pos, eef rotation 6-D, two finger joints)
    "instruction": str
    "environment_state": (ENV_STATE_DIM,) float, only for a privileged diagnostic backbone
        (`policy.needs_env_state`; `PamaeTask.environment_state()`)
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

Devices: `load_policy(ckpt, device="cuda", precision="bf16")` runs the model there (the
defaults, "cpu" and "fp32", are the reported protocol's); observations and the flow noise,
drawn on the CPU from each episode's generator, move to it per call, results come back as numpy.

Diagnostic: `load_policy(ckpt, force_experts=[4, 5])` routes every flow step of a PAMAE policy
to those experts (router weights renormalized over them) instead of its top-k; "topk" then
holds the forced ids.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pamae.common.device import autocast, resolve_device, resolve_precision, to_device
from pamae.common.features import gripper_opening, phi_step
from pamae.models.backbone import pool_context
from pamae.models.checkpoint import CheckpointError, check_finished, load_checkpoint, model_from_checkpoint
from pamae.models.model_config import ACTION_DIM


@dataclass
class Episode:
    """What a policy remembers of one running episode: its own flow-noise generator (seeded by
    the episode, so a trial's noise does not depend on which trials share its batch) and
    ProgressVLA's pooled context of the t = 0 observation."""

    generator: torch.Generator
    pooled_first: torch.Tensor | None = None


class Policy:
    needs_images = True
    # CPU matrix kernels round a batch of 1-3 rows differently from 4 or more (measured: torch
    # 2.13, one thread); a smaller batch is padded to this many rows (copies of its last row,
    # whose outputs are dropped), so a trial's actions are the same whatever its batch.
    MIN_BATCH = 8

    def __init__(
        self,
        checkpoint: dict,
        source: str = "checkpoint",
        force_experts: list[int] | None = None,
        device: str = "cpu",
        precision: str = "fp32",
    ):
        if checkpoint.get("stage") not in ("pretrain", "finetune"):
            raise CheckpointError(f"{source}: unknown training stage {checkpoint.get('stage')!r}")
        check_finished(checkpoint, source)
        self.model, self.normalizer, self.tokenizer = model_from_checkpoint(checkpoint)
        self.device = resolve_device(device)
        self.dtype = resolve_precision(precision, self.device)
        self.model.to(self.device)
        self.method = self.model.method
        if force_experts is not None:
            if not hasattr(self.model.action, "force_experts"):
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
        self.needs_env_state = self.model.needs_env_state  # a privileged diagnostic backbone
        self._episode = self.new_episode(0)

    def new_episode(self, seed: int) -> Episode:
        """The memory of a new episode whose flow noise is seeded by `seed`."""
        return Episode(torch.Generator().manual_seed(int(seed)))

    def reset(self, seed: int = 0) -> None:
        """Start an episode (for `predict_chunk`): reseed the flow noise, forget episode memory."""
        self._episode = self.new_episode(seed)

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
        return torch.stack(images)

    def predict_chunk(self, obs: dict, history: dict) -> tuple[np.ndarray, dict | None]:
        """One chunk for the episode started by the last `reset`."""
        return self.predict_chunks([obs], [history], [self._episode])[0]

    def predict_chunks(
        self, observations: list[dict], histories: list[dict], episodes: list[Episode]
    ) -> list[tuple[np.ndarray, dict | None]]:
        """One chunk for each of several running episodes, in one batched model call.

        Row i sees only observations[i], histories[i] and episodes[i] (its noise is drawn from
        its own generator), so its result is the same as a call with that episode alone.
        """
        if not len(observations) == len(histories) == len(episodes) > 0:
            raise ValueError(
                f"predict_chunks needs as many observations, histories and episodes (at least one), got "
                f"{len(observations)}, {len(histories)} and {len(episodes)}"
            )
        # inference_mode skips autograd's bookkeeping entirely (14% faster per chunk); only
        # ProgressVLA, whose guidance differentiates progress at sampling, keeps plain no_grad.
        mode = torch.no_grad() if self.method.spec.differentiates_at_sampling else torch.inference_mode()
        with mode, autocast(self.device, self.dtype):
            return self._predict_chunks(observations, histories, episodes)

    def _predict_chunks(
        self, observations: list[dict], histories: list[dict], episodes: list[Episode]
    ) -> list[tuple[np.ndarray, dict | None]]:
        count = len(observations)
        rows = list(range(count)) + [count - 1] * max(0, self.MIN_BATCH - count)
        raw_state = torch.as_tensor(np.stack([np.asarray(observations[i]["state"]) for i in rows]))
        tokens = torch.stack(
            [self.tokenizer.encode(observations[i]["instruction"], self.model.cfg.max_tokens) for i in rows]
        )
        images = torch.stack([self._images(observations[i]) for i in rows])
        phi = torch.stack([self._phi(observations[i], histories[i]) for i in rows])
        raw_state, tokens, images, phi = to_device((raw_state.float(), tokens, images, phi), self.device)
        state = self.normalizer.normalize("state", raw_state)
        env_state = None
        if self.needs_env_state:
            env_state = torch.as_tensor(
                np.stack([np.asarray(observations[i]["environment_state"]) for i in rows]),
                dtype=torch.float32,
            ).to(self.device)
        context, mask = self.model.encode(images, tokens, state, env_state)
        cond = self.model.condition(context, mask, state, phi)
        pooled_first = None
        if self.method.spec.keeps_first_context:
            pooled = pool_context(context, mask)
            for i in range(count):
                if int(histories[i]["t"]) == 0:
                    episodes[i].pooled_first = pooled[i : i + 1].clone()
                if episodes[i].pooled_first is None:
                    raise ValueError(
                        f"method {self.method.name} needs the t = 0 observation first; "
                        "start each episode at t = 0"
                    )
            pooled_first = torch.cat([episodes[i].pooled_first for i in rows])
        shape = (1, self.horizon, ACTION_DIM)
        noise = torch.cat(
            [torch.randn(shape, generator=episodes[i].generator) for i in range(count)]
            + [torch.zeros((len(rows) - count, *shape[1:]))]
        ).to(self.device)
        chunk, outputs = self.model.sample(cond, noise, self.flow_steps, pooled_first)
        chunk = self.normalizer.unnormalize("action", chunk.float()).clamp(-1.0, 1.0)
        actions = chunk.cpu().numpy().astype(np.float32)
        if outputs[0].pi is None:
            return [(actions[i], None) for i in range(count)]
        tau = np.array([1.0 - i / self.flow_steps for i in range(self.flow_steps)], dtype=np.float32)
        weights = torch.stack([o.pi_sparse for o in outputs], dim=1).float().cpu().numpy()  # (B, N, M)
        probs = torch.stack([o.pi for o in outputs], dim=1).float().cpu().numpy()
        topk = torch.stack([o.topk for o in outputs], dim=1).cpu().numpy()
        return [
            (actions[i], {"weights": weights[i], "probs": probs[i], "topk": topk[i], "tau": tau})
            for i in range(count)
        ]


def load_policy(
    checkpoint_path: str | Path,
    force_experts: list[int] | None = None,
    device: str = "cpu",
    precision: str = "fp32",
) -> Policy:
    """A ready-to-run policy from a training checkpoint (pretrain or fine-tune); `force_experts`
    (PAMAE only) replaces the top-k by those expert ids (a diagnostic); `device` and
    `precision` as `pamae eval --device/--precision` (pamae.common.device)."""
    return Policy(
        load_checkpoint(Path(checkpoint_path)), str(checkpoint_path), force_experts, device, precision
    )
