"""A stable-baselines3 ``VecEnv`` over natively batched Gymnasium ``VectorEnv``s.

SB3 trains only on its own ``VecEnv`` type. ``DummyVecEnv`` would step ``N`` scalar envs one
by one in Python; this adapter instead steps whole :class:`~drone_rad_env.DroneRadVectorEnv`
batches (one, or several side by side, e.g. one per tier of a training mixture) and only
translates the conventions: SB3 resets an ended sub-environment in the same step and reports the
last observation in ``info["terminal_observation"]`` (the vector envs run with
``AutoresetMode.SAME_STEP``), and it wants a list of per-environment info dicts: each step's
info of every sub-environment (an ended one's of its last step, its reset's in
``reset_infos``), as ``DummyVecEnv`` gives. ``Dict`` observations (``observation="belief_map"``)
are stacked key by key; options set with ``set_options`` reach the next reset; ``render()``
tiles every sub-environment's frame, as SB3's ``VecEnv`` does.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

__all__ = ["IntervalVecEnv", "VectorEnvAdapter", "make_vec_env"]

class VectorEnvAdapter(VecEnv):
    """Wraps Gymnasium ``VectorEnv``s whose ``autoreset_mode`` is ``SAME_STEP``, side by side.

    Args:
        envs: a vector environment, or several with the same spaces (their sub-environments
            follow each other: the first env's, then the second's ...).
        seed: seed of the first reset (sub-environment ``i`` of the whole gets ``seed + i``).
    """

    autoreset_mode = AutoresetMode.SAME_STEP
    """The vector envs' autoreset mode this adapter's steps rely on."""

    def __init__(self, envs: gym.vector.VectorEnv | list[gym.vector.VectorEnv], seed: int | None = None):
        self.envs = list(envs) if isinstance(envs, (list, tuple)) else [envs]
        if not self.envs:
            raise ValueError(f"{type(self).__name__} needs at least one vector env, got none")
        first = self.envs[0]
        for env in self.envs:
            if env.metadata.get("autoreset_mode") != self.autoreset_mode:
                raise ValueError(f"{type(self).__name__} needs vector envs with autoreset_mode=AutoresetMode.{self.autoreset_mode.name}")
            if env.single_observation_space != first.single_observation_space or env.single_action_space != first.single_action_space:
                raise ValueError("the vector envs of a VectorEnvAdapter must share their observation and action spaces")
        self._offsets = np.cumsum([0] + [env.num_envs for env in self.envs])
        super().__init__(int(self._offsets[-1]), first.single_observation_space, first.single_action_space)
        self.render_mode = first.render_mode
        self._seed = seed
        self._actions: np.ndarray | None = None

    def reset(self):
        """Reset every vector env in turn (its seed and options as ``seed`` and ``set_options`` left them).

        Each group's options are checked before any env resets; a vector env that refuses its
        reset changes nothing, and the adapter keeps mirroring its envs: the observations and
        ``reset_infos`` of the groups reset before it are theirs, the others' as they were.
        """
        groups = list(zip(self.envs, self._offsets[:-1], self._offsets[1:]))
        options = [self._group_options(start, stop) or None for _, start, stop in groups]
        if len(getattr(self, "_observations", ())) != len(groups):
            self._observations = [None] * len(groups)
        for g, ((env, start, stop), group_options) in enumerate(zip(groups, options)):
            seed = None if self._seed is None else self._seed + int(start)
            obs, info = env.reset(seed=seed, options=group_options)
            self._observations[g] = obs
            self.reset_infos[start:stop] = _info_rows(info, env.num_envs)
        self._seed = None  # like DummyVecEnv: a seed and options apply to the next reset only
        self._reset_options()
        return _stack(self._observations)

    def _group_options(self, start: int, stop: int) -> dict:
        """The options SB3's ``set_options`` left for sub-environments ``start .. stop``, which one
        vector env resets together: the same dict for every row, or a ``scenario`` each (the
        vector env takes a list of them, one a row)."""
        if len(self._options) != self.num_envs:
            raise ValueError(f"set_options gave {len(self._options)} option dicts for {self.num_envs} sub-environments")
        options = self._options[start:stop]
        if all(option == options[0] for option in options):
            return dict(options[0])
        if all(set(option) == {"scenario"} for option in options):
            return {"scenario": [option["scenario"] for option in options]}
        raise ValueError(f"sub-environments {start}-{stop - 1} are rows of one vector env, reset together: set_options "
                         f"must give them the same options, or each a 'scenario' alone (one a row), got {options}")

    def seed(self, seed: int | None = None):
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        if actions.ndim == 0 or actions.shape[0] != self.num_envs:
            raise ValueError(f"actions must have one row per sub-environment, [{self.num_envs}, ...], got shape {actions.shape}")
        actions = actions.reshape(self.num_envs, -1)
        if isinstance(self.action_space, gym.spaces.Box):
            if actions.shape[1:] != (int(np.prod(self.action_space.shape)),):
                raise ValueError(f"actions must have shape [{self.num_envs}, {int(np.prod(self.action_space.shape))}], "
                                 f"got {np.shape(actions)}")
            if actions.dtype.kind == "f":
                # refused here, before any vector env steps (a later group's refusal came after the
                # earlier groups had stepped); finite ones clipped to the space (as the vector envs
                # clip them) before the cast to float32, so that a huge action is clipped rather
                # than overflowing the cast into inf
                finite = np.isfinite(actions).all(axis=1)
                if not finite.all():
                    raise ValueError(f"actions must be finite, got {actions[~finite][0].tolist()} for sub-environment "
                                     f"{int(np.flatnonzero(~finite)[0])}")
                actions = np.clip(actions, self.action_space.low.ravel(), self.action_space.high.ravel())
        self._actions = np.asarray(actions, dtype=np.float32)

    def _take_actions(self) -> np.ndarray:
        """The actions of the last :meth:`step_async`, used once."""
        if self._actions is None:
            raise RuntimeError("step_wait() needs actions: call step_async(actions) first")
        actions, self._actions = self._actions, None
        return actions

    def step_wait(self):
        actions = self._take_actions()
        observations, rewards, dones, infos = [], [], [], []
        for env, start, stop in zip(self.envs, self._offsets[:-1], self._offsets[1:]):
            obs, reward, terminated, truncated, info = env.step(actions[start:stop])
            done = terminated | truncated
            batch_infos = _info_rows(info, env.num_envs)
            if done.any():
                final = _info_rows(info["final_info"], env.num_envs)
                for i in np.flatnonzero(done):  # the reset's info to reset_infos, the episode's last step's here
                    self.reset_infos[start + i] = batch_infos[i]
                    batch_infos[i] = _episode_end(final[i], info["final_obs"], terminated, truncated, i)
            for i in np.flatnonzero(~done):
                batch_infos[i]["TimeLimit.truncated"] = False  # (as DummyVecEnv: in every step's info)
            observations.append(obs)
            rewards.append(reward)
            dones.append(done)
            infos += batch_infos
        return _stack(observations), np.concatenate(rewards).astype(np.float32), np.concatenate(dones), infos

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def get_images(self):
        images = []
        for env in self.envs:
            frames = env.render()
            images += [] if frames is None else list(frames)
        return images

    # -- attribute access, as SB3's wrappers and callbacks (and the experts' EnvView) use it ---------

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return [int(i) for i in indices]

    def _owner(self, i: int) -> tuple[gym.vector.VectorEnv, int]:
        k = int(np.searchsorted(self._offsets, i, side="right") - 1)
        return self.envs[k], i - int(self._offsets[k])

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self._owner(i)[0].unwrapped, attr_name) for i in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        for i in self._indices(indices):
            setattr(self._owner(i)[0].unwrapped, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        """Each sub-environment's share of the method's result: a batch method of a vector env
        (``known_scene()``, ``posterior()``, ``true_source()``) answers for all of its rows at once,
        of which sub-environment ``i`` gets row ``i``."""
        results: dict[int, Any] = {}
        out = []
        for i in self._indices(indices):
            env, row = self._owner(i)
            if id(env) not in results:
                results[id(env)] = getattr(env.unwrapped, method_name)(*method_args, **method_kwargs)
            out.append(_row(results[id(env)], row))
        return out

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]


class IntervalVecEnv(VectorEnvAdapter):
    """An SB3 ``VecEnv`` whose step is one measurement interval: a decision per reading.

    For the goal layer (:class:`~agents.guidance.GoalLayer`), which reads its command only when
    a reading arrives: each step holds every sub-environment's command for the interval's
    control steps, flown by the layer, and returns the observation of the next reading with the
    interval's summed reward. The vector envs run with ``AutoresetMode.DISABLED``: a
    sub-environment that ends within the interval waits, as it ended, for the interval's end,
    and is reset then, so that every sub-environment's readings stay in step with the others'.
    The time limit must fall on a reading: ``max_episode_steps`` a multiple of the interval.

    Args:
        envs: DroneRad vector envs (``autoreset_mode=AutoresetMode.DISABLED``), side by side.
        settings: the goal layer's settings.
        seed: as :class:`VectorEnvAdapter`'s.
    """

    autoreset_mode = AutoresetMode.DISABLED

    def __init__(self, envs, settings, seed: int | None = None):
        from agents.guidance import GoalLayer

        super().__init__(envs, seed)
        if isinstance(self.observation_space, gym.spaces.Dict):
            raise ValueError("an IntervalVecEnv needs the flat observation (observation='features'): the goal layer "
                             "decodes it, and has no use for the belief_map's image")
        self.layers = [GoalLayer(env, settings) for env in self.envs]
        intervals = {int(env.unwrapped.config.steps_per_measurement) for env in self.envs}
        if len(intervals) != 1:
            raise ValueError(f"the vector envs of an IntervalVecEnv must read at the same control steps, got intervals of "
                             f"{sorted(intervals)} steps")
        self.steps_per_interval = intervals.pop()
        for env in self.envs:
            limit = int(env.unwrapped.config.max_episode_steps)
            if limit % self.steps_per_interval:
                raise ValueError(f"an IntervalVecEnv needs max_episode_steps a multiple of the measurement interval's "
                                 f"{self.steps_per_interval} steps (a time limit inside an interval would end episodes "
                                 f"on an observation between readings, which the policy never decides on), got {limit}")

    def step_wait(self):
        actions = self._take_actions()
        observations, rewards, dones, infos = [], [], [], []
        for g, (env, layer, start, stop) in enumerate(zip(self.envs, self.layers, self._offsets[:-1], self._offsets[1:])):
            commands = actions[start:stop]
            obs = self._observations[g]
            n = env.num_envs
            total = np.zeros(n, dtype=np.float32)
            ended = np.zeros(n, dtype=bool)
            endings: dict[int, dict[str, Any]] = {}
            for _ in range(self.steps_per_interval):
                obs, reward, terminated, truncated, info = env.step(layer.act(obs, commands))
                total += reward.astype(np.float32)  # (0 for the ended ones, which wait; SB3's float32)
                now = terminated | truncated
                if now.any():
                    rows = _info_rows(info, n)
                    for i in np.flatnonzero(now):
                        endings[int(i)] = _episode_end(rows[i], obs, terminated, truncated, i)
                ended |= now
                if ended.all():
                    break
            batch_infos = _info_rows(info, n)  # the interval's last step's, or an ended row's last
            batch_infos = [endings.get(i, {**row, "TimeLimit.truncated": False}) for i, row in enumerate(batch_infos)]
            if ended.any():
                obs, reset_info = env.reset(options={"reset_mask": ended})
                reset_rows = _info_rows(reset_info, n)
                for i in np.flatnonzero(ended):
                    self.reset_infos[start + i] = reset_rows[i]
            self._observations[g] = obs
            observations.append(obs)
            rewards.append(total)
            dones.append(ended)
            infos += batch_infos
        return _stack(observations), np.concatenate(rewards), np.concatenate(dones), infos


def _stack(observations: list):
    """The vector envs' observation batches as one, row after row (a ``Dict``'s key by key)."""
    if isinstance(observations[0], dict):
        return {key: np.concatenate([obs[key] for obs in observations]) for key in observations[0]}
    return np.concatenate(observations)


def _info_rows(info: dict, n: int) -> list[dict[str, Any]]:
    """A Gymnasium vector info (arrays of ``n`` rows, ``_key`` masks) as ``n`` dicts, as
    ``gymnasium.wrappers.vector.DictInfoToList`` splits it (its converter is private, so the few
    lines are here); ``final_obs`` and ``final_info`` are left to the episode end's entry."""
    rows: list[dict[str, Any]] = [{} for _ in range(n)]
    for key, value in info.items():
        if key.startswith("_") or key in ("final_obs", "final_info"):
            continue
        values = _info_rows(value, n) if isinstance(value, dict) else value
        present = info.get(f"_{key}")
        for i in range(n):
            if present is None or present[i]:
                rows[i][key] = values[i].item() if isinstance(values[i], np.generic) else values[i]
    return rows


def _episode_end(info: dict[str, Any], last_obs, terminated: np.ndarray, truncated: np.ndarray, i: int) -> dict[str, Any]:
    """SB3's info of sub-environment ``i``'s episode end: its last step's ``info``, its last
    observation, and whether the time limit ended it (SB3 bootstraps the value there)."""
    entry = dict(info)
    # a batch's row, or (``final_obs`` of a Dict space: an object array of dicts) a row's dict
    row = {key: value[i] for key, value in last_obs.items()} if isinstance(last_obs, dict) else last_obs[i]
    entry["terminal_observation"] = ({key: np.array(value) for key, value in row.items()} if isinstance(row, dict)
                                     else np.array(row))
    entry["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
    return entry


def _row(result, i: int):
    """Row ``i`` of a batch result (an object with ``row``, or an array), or the result itself."""
    if hasattr(result, "row"):
        return result.row(i)
    if isinstance(result, np.ndarray) and result.ndim >= 1:
        return result[i : i + 1]
    return result


def make_vec_env(num_envs: int | list[tuple[int, dict]], seed: int | None = None, env_id: str = "DroneRad-v7",
                 wrap=None, goals=None, **env_kwargs) -> VectorEnvAdapter:
    """Sub-environments of ``env_id`` as one SB3 ``VecEnv``, each group stepped in one compiled call.

    ``num_envs`` is a count (with ``env_kwargs``), or a list of ``(count, keywords)`` groups (a
    training mixture, e.g. one group per tier). ``wrap`` (e.g. the action layer's vector
    wrapper) is applied to each group's vector env; with ``goals`` (the goal layer's
    :class:`~agents.guidance.GuidanceSettings`) the ``VecEnv`` steps an interval at a time
    (:class:`IntervalVecEnv`).
    """
    if wrap is not None and goals is not None:
        raise ValueError("make_vec_env takes an action layer's wrapper or the goal layer's settings, not both")
    groups = num_envs if isinstance(num_envs, list) else [(num_envs, env_kwargs)]
    mode = AutoresetMode.SAME_STEP if goals is None else AutoresetMode.DISABLED
    envs = []
    for count, keywords in groups:
        env = gym.make_vec(env_id, num_envs=int(count), vectorization_mode="vector_entry_point", autoreset_mode=mode,
                           **keywords)
        envs.append(wrap(env) if wrap is not None else env)
    return VectorEnvAdapter(envs, seed=seed) if goals is None else IntervalVecEnv(envs, goals, seed=seed)
