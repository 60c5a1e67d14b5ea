"""agents.agent: the policy's features, the normalizer, checkpoints (refused when damaged) and the shipped model."""

import shutil
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import yaml

from agents.agent import Normalizer, PPOAgent, policy_features
from agents.evaluation import Chunk, run_chunk
from helpers import causes_of_flight


def test_policy_features_without_the_belief():
    layout = gym.make("DroneRad-v7").unwrapped.layout
    names = [layout.features[i][0] for i in policy_features(layout, "belief_free")]
    assert "reading" in names and "obstacle0_dx" in names and "time_left" in names
    assert not any(name.startswith(("estimate", "credible", "mode_mass", "second_mode", "entropy")) for name in names)
    assert len(policy_features(layout)) == layout.size
    with pytest.raises(ValueError, match="belief_free"):
        policy_features(layout, "none")


def test_an_agent_runs_in_every_tier_and_refuses_another_slot_count(short_run):
    for keywords in ({"tier": "cluttered"}, {"max_obstacles": 0}):
        env = gym.make("DroneRad-v7", **keywords)
        obs, _ = env.reset(seed=1)
        assert PPOAgent.load(env, short_run).predict(obs)[0].shape == (2,)
    with pytest.raises(ValueError, match="observed_obstacles"):
        PPOAgent.load(gym.make("DroneRad-v7", observed_obstacles=6), short_run)


def test_the_agent_refuses_observations_that_are_not_the_environments_own(short_run):
    env = gym.make("DroneRad-v7")
    agent = PPOAgent.load(env, short_run)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        agent.predict(np.full_like(obs, np.nan))
    with pytest.raises(ValueError, match="shape"):
        agent.predict(obs[:-1])
    wrapped = gym.wrappers.NormalizeObservation(gym.make("DroneRad-v7"))
    normalized, _ = wrapped.reset(seed=0)
    normalized, *_ = wrapped.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(ValueError, match="NormalizeObservation"):
        PPOAgent.load(wrapped, short_run).predict(normalized)
    with pytest.raises(ValueError, match="real numbers"):
        agent.predict(obs + 0j)
    with pytest.raises(ValueError, match="real numbers"):
        agent.predict(obs.astype(str))
    belief_map = gym.make("DroneRad-v7", observation="belief_map")
    observation, _ = belief_map.reset(seed=0)
    with pytest.raises(ValueError, match="flat observation"):
        PPOAgent.load(belief_map, short_run).predict(observation)


@pytest.mark.parametrize("damage, match", [
    (lambda run: (run / "normalizer.npz").unlink(), "normalizer.npz"),
    (lambda run: (run / "model.zip").write_bytes((run / "model.zip").read_bytes()[:300]), "model.zip"),
    (lambda run: (run / "model.zip").write_bytes(b"not a model at all"), "model.zip"),
    (lambda run: _garble_zip(run / "model.zip"), "model.zip"),
    (lambda run: (run / "normalizer.npz").write_bytes((run / "normalizer.npz").read_bytes()[:100]), "normalizer.npz"),
    (lambda run: np.savez(run / "normalizer.npz", mean=np.zeros(3), var=np.ones(3), clip=10.0, epsilon=1e-8), "normalizer.npz"),
    (lambda run: (run / "normalizer.npz").write_bytes(b"\x80\x04K\x01."), "normalizer.npz"),  # a pickle, not arrays
    (lambda run: (run / "config.yml").write_text("n_envs: [1, 2\n"), "config.yml"),
    (lambda run: (run / "config.yml").write_text("- just\n- a list\n"), "config.yml"),
    (lambda run: _edit_config(run, lambda c: c.update(surprise=1)), "surprise"),
    (lambda run: _edit_config(run, lambda c: c["guidance"].update(max_accel=-2)), "max_accel"),
    (lambda run: _edit_config(run, lambda c: c["guidance"].update(speed=9)), "speed"),
    (lambda run: (run / "config.yml").unlink(), "config.yml"),
    (lambda run: (run / "config.yml").write_bytes(b"\x80\x81\xfe\xff binary"), "config.yml.*not a text file"),
    (lambda run: _edit_config(run, lambda c: c.update(normalize=3)), "config.yml: 'normalize' must be a mapping"),
    (lambda run: _edit_config(run, lambda c: c.update(normalize={"norm_obs": "no"})), "config.yml: normalize.norm_obs"),
    (lambda run: _edit_config(run, lambda c: c.update(observed_obstacles="x")), "config.yml: observed_obstacles"),
    (lambda run: _edit_config(run, lambda c: c.update(observed_obstacles=-1)), "config.yml: observed_obstacles"),
    # cut short: the guidance (the goal layer) would have fallen back to the acceleration layer
    (lambda run: (run / "config.yml").write_text(_cut_before(run / "config.yml", "guidance:")), r"config.yml lacks \["),
    (lambda run: _edit_config(run, lambda c: c.pop("versions")), r"config.yml lacks \['versions'\]"),
    (lambda run: _edit_config(run, lambda c: c.update(normalize={"norm_obs": False})), "normalizer.npz is there, but"),
    (lambda run: _edit_normalizer(run, clip=np.array([10.0, 10.0])), "normalizer.npz: clip must be one number"),
    (lambda run: _edit_normalizer(run, clip=0.0), "normalizer.npz: clip must be positive"),
    (lambda run: _edit_normalizer(run, epsilon=-1.0), "normalizer.npz: .*epsilon non-negative"),
    (lambda run: _edit_normalizer(run, clip=np.inf), "normalizer.npz holds non-finite"),
    (lambda run: _edit_normalizer(run, epsilon=0.0, var=lambda var: np.where(np.arange(len(var)) == 2, 0.0, var)),
     "normalizer.npz: var \\+ epsilon"),
    (lambda run: _edit_normalizer(run, var=lambda var: var[:-1]), "normalizer.npz holds statistics of"),
    (lambda run: _edit_config(run, lambda c: c.update(env_id="DroneRad-v4")), "trained on 'DroneRad-v4', not one of this version's"),
    (lambda run: _edit_config(run, lambda c: c.update(env_id="CartPole-v1")), "trained on 'CartPole-v1'"),
    (lambda run: _edit_config(run, lambda c: c.update(env_kwargs={"measurement_interval": 0.5, "control_period": 0.05})),
     r"trained with control_period=0.05, the environment has control_period=0.1"),
    (lambda run: _edit_config(run, lambda c: c.update(mixture=[{"share": 1.0, "keywords": {"capture_radius": 0.2}}])),
     r"trained with capture_radius=0.2"),
])
def test_a_damaged_checkpoint_is_refused_naming_the_file(short_run, tmp_path, damage, match):
    run = tmp_path / "run"
    shutil.copytree(short_run, run)
    damage(run)
    with pytest.raises(ValueError, match=match):
        PPOAgent.load(gym.make("DroneRad-v7"), run)


def test_a_checkpoint_that_is_not_a_path_is_a_type_error_that_says_so():
    with pytest.raises(TypeError, match="checkpoint must be a path .* got NoneType"):
        PPOAgent.load(gym.make("DroneRad-v7"), None)


def _garble_zip(path):
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as archive:
        start = archive.infolist()[0].header_offset + 40
    data[start : start + 200] = bytes(200)  # the first member's bytes zeroed: its checksum no longer holds
    path.write_bytes(bytes(data))


def _cut_before(path, key):
    """The text of ``path`` up to the line of ``key``: a file cut short between two settings."""
    text = path.read_text()
    return text[: text.index(key)]


def _edit_config(run, edit):
    config = yaml.safe_load((run / "config.yml").read_text())
    edit(config)
    with open(run / "config.yml", "w") as f:
        yaml.safe_dump(config, f)


def _edit_normalizer(run, **changes):
    """Rewrite ``normalizer.npz`` with some arrays replaced (by a value, or a function of the old one)."""
    with np.load(run / "normalizer.npz") as data:
        arrays = {name: data[name] for name in data.files}
    for name, change in changes.items():
        arrays[name] = change(arrays[name]) if callable(change) else change
    np.savez(run / "normalizer.npz", **arrays)


def test_the_normalizer_saves_plain_arrays(tmp_path):
    normalizer = Normalizer(np.arange(3.0), np.ones(3), 5.0, 1e-8)
    normalizer.save(tmp_path / "n.npz")
    loaded = Normalizer.load(tmp_path / "n.npz", 3)
    np.testing.assert_array_equal(loaded(np.array([[10.0, 1.0, 2.0]])), [[5.0, 0.0, 0.0]])
    with np.load(tmp_path / "n.npz", allow_pickle=False) as data:  # readable without unpickling anything
        assert set(data.files) == {"mean", "var", "clip", "epsilon"}


@pytest.mark.slow
@pytest.mark.parametrize("tier", ["default", "weak", "shielded", "cluttered"])
def test_shipped_checkpoint_reaches_its_success_rate_in_every_tier(tier):
    """Sixteen fixed held-out scenes per tier: at least 90 % captured, no collision."""
    env = gym.make_vec("DroneRad-v7", num_envs=16, tier=tier, vectorization_mode="vector_entry_point")
    agent = PPOAgent.load(env)
    causes = causes_of_flight(env, lambda obs: agent.predict(obs)[0], seed=4_300_000)
    assert (causes == "capture").mean() >= 0.9, causes
    assert "collision" not in causes.tolist(), causes


def test_a_scene_flies_the_same_whatever_shares_its_batch():
    """Each row inferred alone: the shipped agent's record of a scene is the same in a batch of
    three as flown alone (inferred together, torch's products round with the batch's size, and
    weak seed 1,000,002 took 6.6 s in a batch of three, 6.5 s alone)."""
    env = {"tier": "weak"}
    together = run_chunk(Chunk("weak", env, "PPO", 1_000_000, 3))
    alone = [run_chunk(Chunk("weak", env, "PPO", 1_000_000 + i, 1))[0] for i in range(3)]
    assert together == alone


def test_a_recurrent_agent_infers_each_row_alone_with_its_own_memory():
    """A RecurrentPPO agent (sb3-contrib) flies a batch of three as three agents fly each row
    alone: each row's commands come from its own inference and its own LSTM state."""
    RecurrentPPO = pytest.importorskip("sb3_contrib").RecurrentPPO
    from agents.guidance import GuidanceSettings, make_layer

    def agent_for(env):
        layer = make_layer(env, GuidanceSettings())
        features = policy_features(layer.layout, "all")
        space = gym.spaces.Box(-np.inf, np.inf, (len(features),), np.float32)
        model = RecurrentPPO("MlpLstmPolicy", _Spaces(space), n_steps=8, batch_size=8, seed=0, device="cpu")
        return PPOAgent(model, None, layer, features)

    together = gym.make_vec("DroneRad-v7", num_envs=3, vectorization_mode="vector_entry_point")
    alone = [gym.make_vec("DroneRad-v7", num_envs=1, vectorization_mode="vector_entry_point") for _ in range(3)]
    agent, agents = agent_for(together), [agent_for(env) for env in alone]
    assert agent.recurrent
    obs, _ = together.reset(seed=0)
    rows = [env.reset(seed=i)[0] for i, env in enumerate(alone)]
    for _ in range(12):
        actions, _ = agent.predict(obs)
        for i, (env, single) in enumerate(zip(alone, agents)):
            action, _ = single.predict(rows[i])
            np.testing.assert_array_equal(actions[i], action[0])
            rows[i] = env.step(action)[0]
        obs = together.step(actions)[0]


class _Spaces(gym.Env):
    """An env of given observation space and the layer's command space, for building a model untrained."""

    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, observation_space):
        self.observation_space = observation_space

    def reset(self, *, seed=None, options=None):
        return np.zeros(self.observation_space.shape, np.float32), {}

    def step(self, action):
        return np.zeros(self.observation_space.shape, np.float32), 0.0, False, False, {}


def test_the_agent_acts_the_same_on_an_observation_given_twice():
    # a second call on one step gets the same actions and advances nothing (the expert's plan, the shield's
    # committed backup): the flight is the one of a single call per step
    env_once, env_twice = gym.make_vec("DroneRad-v7", num_envs=2), gym.make_vec("DroneRad-v7", num_envs=2)
    once, twice = PPOAgent.load(env_once), PPOAgent.load(env_twice)
    obs_once, obs_twice = env_once.reset(seed=5)[0], env_twice.reset(seed=5)[0]
    for _ in range(25):
        action = once.predict(obs_once)[0]
        first, second = twice.predict(obs_twice)[0], twice.predict(obs_twice)[0]
        np.testing.assert_array_equal(first, second)
        np.testing.assert_array_equal(action, first)
        obs_once, obs_twice = env_once.step(action)[0], env_twice.step(first)[0]


@pytest.mark.parametrize("mixture, message", [
    (5, r"mixture must be a list of \{share, keywords\}, got 5"),
    ("abc", r"mixture must be a list of \{share, keywords\}, got 'abc'"),
    (["x"], r"mixture must be a list of \{share, keywords\}, got \['x'\]"),
    ([{"share": 1, "keywords": {}, "weight": 2}], r"mixture group 0 has unknown keys \['weight'\]"),
    ([{"share": -1}], r"mixture shares must be positive"),
    ([{"share": 1, "keywords": 3}], r"mixture group 0's keywords must be a mapping"),
])
def test_a_run_config_with_a_bad_mixture_is_refused_naming_the_file_and_the_field(tmp_path, mixture, message):
    """A ``mixture`` training would refuse was a TypeError at load (``5``) or accepted silently
    (``"abc"``, ``["x"]``); it is checked as training checks it, the error naming the file."""
    from agents.agent import SHIPPED_CHECKPOINT

    run = tmp_path / "run"
    shutil.copytree(SHIPPED_CHECKPOINT, run)
    _edit_config(run, lambda c: c.update(mixture=mixture))
    with pytest.raises(ValueError, match=rf"{run / 'config.yml'}: {message}"):
        PPOAgent.load(gym.make("DroneRad-v7"), run)
