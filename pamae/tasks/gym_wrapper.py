"""robosuite's `GymWrapper` with seeded resets: `reset(seed=s)` starts episode `s`.

robosuite's own `GymWrapper.reset(seed)` seeds only numpy's global generator, which neither
robosuite's tasks nor ours draw from (they draw from `env.rng`), so two resets with one seed
give two different scenes. Here `reset(seed=s)` is `env.reset_episode(s)`, the episode that
seed `s` names everywhere else in this project (collection, evaluation); `reset()` without a
seed draws the next episode from the env's generator, as robosuite's wrapper does. Everything
else is robosuite's wrapper. Needs gymnasium (`pip install -e .[gym]`).
"""

from __future__ import annotations

import pamae.tasks.sim  # noqa: F401 - robosuite's settings must precede its import

# isort: split
from robosuite.wrappers import GymWrapper as RobosuiteGymWrapper


class GymWrapper(RobosuiteGymWrapper):
    """A gymnasium env over a PAMAE task; `reset(seed=s)` gives episode `s` every time."""

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is None:
            return super().reset(options=options)
        if not isinstance(seed, int):
            raise TypeError(f"seed must be an int, got {type(seed).__name__}")
        ob_dict = self.env.reset_episode(seed)
        return (self._flatten_obs(ob_dict) if self.flatten_obs else self._filter_obs(ob_dict)), {}
