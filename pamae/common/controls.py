"""Positive controls (docs/design.md §9): a trained method's own checkpoint, deliberately degraded.

A control is an entry of `methods:` with `kind: control`; it is never trained:

    pi0_noisy: {kind: control, of: pi0, action_noise: 0.3}

evaluates method `of`'s fine-tuned checkpoint with N(0, action_noise^2) added to every executed
arm action, so the only difference from `of` is the noise. It must come out significantly worse
than `of`, which shows that the evaluation budget detects a real drop.

The noise has its own generator, seeded by the trial's env seed and a constant stream id, never
the policy's flow-noise generator: the policy draws the same flow noise as without the control,
and a trial's noise does not depend on its position in a batch of trials.
"""

from __future__ import annotations

import numpy as np

from pamae.common.features import ARM_DIMS  # OSC_POSE delta: 3 position + 3 rotation, then the gripper

CONTROL_KIND = "control"
ACTION_LOW, ACTION_HIGH = -1.0, 1.0
NOISE_STREAM = 0xAC7  # second word of the noise generator's seed; keeps it apart from other streams


def is_control(config: dict, method: str) -> bool:
    return config["methods"][method]["kind"] == CONTROL_KIND


def trained_methods(config: dict) -> list[str]:
    """The methods that are fine-tuned (every method but the controls), in config order."""
    return [name for name in config["methods"] if not is_control(config, name)]


def policy_method(config: dict, method: str) -> str:
    """The method whose checkpoint `method` evaluates: `of` for a control, else itself."""
    return config["methods"][method]["of"] if is_control(config, method) else method


def action_noise(config: dict, method: str) -> float:
    """Sigma of the executed-action noise: the control's `action_noise`, 0 for other methods."""
    return float(config["methods"][method]["action_noise"]) if is_control(config, method) else 0.0


class ActionNoise:
    """Adds N(0, sigma^2) to the arm dims of each executed action, then clips to the action range.

    One instance per episode; with sigma 0 actions pass through untouched and nothing is drawn.
    """

    def __init__(self, sigma: float, env_seed: int):
        if not sigma >= 0:
            raise ValueError(f"--action-noise must be >= 0, got {sigma}")
        self.sigma = float(sigma)
        self.rng = np.random.default_rng([int(env_seed), NOISE_STREAM])

    def __call__(self, action: np.ndarray) -> np.ndarray:
        if self.sigma == 0:
            return action
        noisy = np.array(action, dtype=np.float64)
        noisy[:ARM_DIMS] += self.rng.normal(0.0, self.sigma, ARM_DIMS)
        return np.clip(noisy, ACTION_LOW, ACTION_HIGH)
