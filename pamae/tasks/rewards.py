"""robosuite's reward convention for our tasks: 1 on success, or with `reward_shaping` a staged
progress in [0, 1) through the task's sub-goals (`reward_stages()`), times `reward_scale`.

`StagedReward` is a mixin of `pamae.tasks.base.PamaeTask`; `reaching` and `staged_progress` are
the terms a task's `reward_stages` builds from. Neither touches the physics.
"""

from __future__ import annotations

import numpy as np

REACH_GAIN = 10.0  # 1/m, robosuite's `Lift` reaching reward


def reaching(distance: float) -> float:
    """robosuite's reaching term (`Lift.reward`): 1 at distance 0, 0.46 at 6 cm, 0.04 at 20 cm."""
    return float(1.0 - np.tanh(REACH_GAIN * distance))


def staged_progress(stages: list[float | None]) -> float:
    """Progress through an ordered chain of n sub-goals followed by success, in [0, 1).

    `stages[i]` is None while sub-goal i's precondition does not hold, else its progress
    p_i in [0, 1]; the value is max over the active stages of (i + p_i) / (n + 1), so a later
    sub-goal always outweighs an earlier one (robosuite's `Stack` takes the max over its staged
    terms the same way) and success, stage n, is worth 1.
    """
    values = [(index + min(max(float(p), 0.0), 1.0)) for index, p in enumerate(stages) if p is not None]
    return max(values, default=0.0) / (len(stages) + 1)


class StagedReward:
    """`reward()`, what robosuite's `step` returns (a PamaeTask supplies `_check_success`,
    `_known_success`, `reward_shaping` and `reward_scale`)."""

    def reward(self, action=None) -> float:
        """1 on success, else 0, or with `reward_shaping` the staged progress `shaped_reward()`
        in [0, 1); times `reward_scale` (None: unscaled), as robosuite's tasks do. This is
        what `step` returns; its info has "success". `action` is not used."""
        success = self._known_success
        if success is None:
            success = bool(self._check_success())
        if success:
            value = 1.0
        elif self.reward_shaping:
            value = self.shaped_reward()
        else:
            value = 0.0
        return value if self.reward_scale is None else value * float(self.reward_scale)

    def shaped_reward(self) -> float:
        """`staged_progress` of the task's `reward_stages()` (success itself is not checked)."""
        return staged_progress(self.reward_stages())

    def progress(self, success: bool) -> float:
        """How far along the chain of sub-goals the episode is now: 1 at success, else
        `shaped_reward()` (what evaluation records as an episode's furthest point)."""
        return 1.0 if success else self.shaped_reward()

    def reward_stages(self) -> list[float | None]:
        """Progress in [0, 1] of each sub-goal, in the expert's order (None: not reached yet)."""
        return []
