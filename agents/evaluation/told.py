"""Told the source: the observation's belief replaced by the truth.

A policy's time to capture mixes two things: how fast it *finds* the source (the search) and
how fast it *flies* to a source it knows. Flying the same scenes again with the belief features
of the observation rewritten to a point belief at the true source separates them: the told
time is the policy's own flight time, and its search time is what the belief costs it. The
oracle (the iLQR expert reading the truth) is the same idea as a fixed reference; this is each
policy's own.

The rewrite (by feature name, :class:`~drone_rad_env.ObservationLayout`): the estimate offsets
become ``truth - drone`` (scaled and, for the fine offsets, clipped as the encoder does),
``estimate_reliable = 1``, ``estimate_std = 0``, ``credible_radius = 0``, ``mode_mass = 1`` and
no second mode (its offsets and mass 0). The entropy feature is left as the belief reports it
by default: a point belief has no finite differential entropy, and no clipped number stands
for it faithfully (``entropy=`` sets one, in nats). With ``observation="belief_map"`` the
posterior image becomes the truth's cell alone.

With ``from_reading=k`` only the rows whose belief holds ``k`` readings or more are told (the
others keep their own belief): how much a policy would win by knowing the source from its
``k``-th reading on, which bounds what a better choice of where to measure can win.

What a policy reads beside the observation is not rewritten: a policy that plans on
``env.unwrapped.posterior()`` (the information-seeking expert) still sees the belief there.
"""

from __future__ import annotations

import numpy as np
from gymnasium.vector import VectorEnv, VectorObservationWrapper

from drone_rad_env.observation import ENTROPY_SCALE, FINE_RANGE, LENGTH_SCALE
from drone_rad_env.validation import integer

__all__ = ["TellTheSource"]


class TellTheSource(VectorObservationWrapper):
    """Puts the true source (``env.unwrapped.true_source()``) into the belief features of every observation.

    Args:
        env: a DroneRad vector env (next-step autoreset, as the suite uses).
        entropy: the entropy [nats] to report, or None to leave the belief's own.
        from_reading: tell only the rows whose belief holds at least this many readings (1:
            every observation, the first reading being taken at the reset).

    Example:
        >>> import gymnasium as gym, drone_rad_env
        >>> envs = TellTheSource(gym.make_vec("DroneRad-v7", num_envs=2, vectorization_mode="vector_entry_point"))
        >>> obs, _ = envs.reset(seed=0)
        >>> float(obs[0, envs.unwrapped.layout.index("credible_radius")])
        0.0
    """

    def __init__(self, env: VectorEnv, entropy: float | None = None, from_reading: int = 1):
        super().__init__(env)
        base = env.unwrapped
        if not (hasattr(base, "true_source") and hasattr(base, "layout")):
            raise ValueError(f"TellTheSource needs a DroneRad vector env, got {env!r}")
        self.entropy = None if entropy is None else float(entropy)
        self.from_reading = integer(from_reading, "from_reading", 1)
        layout = base.layout
        self._columns = {name: layout.index(name) for name in (
            "estimate_dx", "estimate_dy", "estimate_fine_dx", "estimate_fine_dy", "estimate_reliable", "estimate_std",
            "credible_radius", "mode_mass", "second_mode_dx", "second_mode_dy", "second_mode_mass", "entropy")}
        self._low, self._high = layout.low, layout.high

    def observations(self, observations):
        told = None if self.from_reading == 1 else self.env.unwrapped.posterior().estimate.n_readings >= self.from_reading
        if isinstance(observations, dict):
            return {**observations, "features": _where(told, self._features(observations["features"]), observations["features"]),
                    "belief": _where(told, self._image(observations["belief"]), observations["belief"])}
        return _where(told, self._features(observations), observations)

    def _features(self, features: np.ndarray) -> np.ndarray:
        base = self.env.unwrapped
        offset = base.true_source() - base.state[:, :2]
        out = np.array(features, dtype=np.float32, copy=True)
        c = self._columns
        for axis, (coarse, fine) in enumerate((("estimate_dx", "estimate_fine_dx"), ("estimate_dy", "estimate_fine_dy"))):
            out[:, c[coarse]] = np.clip(offset[:, axis] / LENGTH_SCALE, self._low[c[coarse]], self._high[c[coarse]])
            out[:, c[fine]] = np.clip(offset[:, axis], -FINE_RANGE, FINE_RANGE)
        out[:, c["estimate_reliable"]] = 1.0
        out[:, c["mode_mass"]] = 1.0
        for name in ("estimate_std", "credible_radius", "second_mode_dx", "second_mode_dy", "second_mode_mass"):
            out[:, c[name]] = 0.0
        if self.entropy is not None:
            column = c["entropy"]
            out[:, column] = np.clip(self.entropy / ENTROPY_SCALE, self._low[column], self._high[column])
        return out

    def _image(self, image: np.ndarray) -> np.ndarray:
        """The posterior image (cell masses over the peak) of a belief that is the truth's cell alone."""
        base = self.env.unwrapped
        arena = base.known_scene().arena  # [n, 3] x_min, x_max, ceiling
        source = base.true_source()
        nx, ny = base.config.belief.grid  # the image is flat, row by row
        ix = np.clip(((source[:, 0] - arena[:, 0]) / (arena[:, 1] - arena[:, 0]) * nx).astype(int), 0, nx - 1)
        iy = np.clip((source[:, 1] / arena[:, 2] * ny).astype(int), 0, ny - 1)
        out = np.zeros_like(image)
        out[np.arange(len(out)), iy * nx + ix] = 1.0
        return out


def _where(rows: np.ndarray | None, told: np.ndarray, own: np.ndarray) -> np.ndarray:
    """The told observations in ``rows`` (every row for None), the env's own in the others."""
    if rows is None:
        return told
    told[~rows] = own[~rows]
    return told
