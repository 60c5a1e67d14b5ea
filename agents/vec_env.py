"""A stable-baselines3 ``VecEnv`` over a natively batched Gymnasium ``VectorEnv``.

SB3 trains only on its own ``VecEnv`` type. ``DummyVecEnv`` would step ``N`` scalar envs one
by one in Python; this adapter instead steps the whole :class:`~drone_rad_env.DroneRadVectorEnv`
batch in one numpy pass and only translates the conventions: SB3 resets an ended
sub-environment in the same step and reports the last observation in
``info["terminal_observation"]`` (the vector env is run with ``AutoresetMode.SAME_STEP``),
and it wants a list of per-environment info dicts.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

__all__ = ["VectorEnvAdapter", "make_vec_env"]

_INFO_KEYS = ("is_success", "cause", "distance")


class VectorEnvAdapter(VecEnv):
    """Wraps a Gymnasium ``VectorEnv`` whose ``autoreset_mode`` is ``SAME_STEP``.

    Args:
        env: the vector environment.
        seed: seed of the first reset (sub-environment ``i`` gets ``seed + i``).
    """

    def __init__(self, env: gym.vector.VectorEnv, seed: int | None = None):
        if env.metadata.get("autoreset_mode") != AutoresetMode.SAME_STEP:
            raise ValueError("VectorEnvAdapter needs a vector env with autoreset_mode=AutoresetMode.SAME_STEP")
        self.env = env
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
        self.render_mode = env.render_mode
        self._seed = seed
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        obs, _ = self.env.reset(seed=self._seed)
        self._seed = None  # like DummyVecEnv: a seed applies to the next reset only
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def seed(self, seed: int | None = None):
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1)

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.env.step(self._actions)
        done = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done.any():
            final_obs, final = info["final_obs"], info["final_info"]
            for i in np.flatnonzero(done):
                entry = {key: final[key][i].item() if hasattr(final[key][i], "item") else final[key][i] for key in _INFO_KEYS if key in final}
                entry["terminal_observation"] = final_obs[i]
                entry["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                infos[i] = entry
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        self.env.close()

    def render(self, mode: str | None = None):
        frames = self.env.render()
        return None if frames is None else frames[0]

    def get_images(self):
        frames = self.env.render()
        return [] if frames is None else list(frames)

    # -- attribute access, as SB3's wrappers and callbacks use it ------------------------------

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        value = getattr(self.env.unwrapped, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.env.unwrapped, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        result = getattr(self.env.unwrapped, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]


def make_vec_env(num_envs: int, seed: int | None = None, env_id: str = "DroneRad-v0", **env_kwargs) -> VectorEnvAdapter:
    """``num_envs`` sub-environments of ``env_id`` as one SB3 ``VecEnv``, stepped in one numpy pass."""
    env = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point",
                       autoreset_mode=AutoresetMode.SAME_STEP, **env_kwargs)
    return VectorEnvAdapter(env, seed=seed)
