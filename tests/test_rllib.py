"""RLlib's PPO on DroneRad: one small training iteration, its run folder, and the agent that runs it.

Needs Ray RLlib (the ``[rllib]`` extra, which pins gymnasium 1.2.2): CI runs this file in a
second environment with it installed.
"""

import gymnasium as gym
import numpy as np
import pytest
import yaml

pytest.importorskip("ray.rllib")

import drone_rad_env  # noqa: E402,F401
from agents.agent import PPOAgent  # noqa: E402
from agents.rllib import RLLIB_HYPERPARAMS, load_rllib_hyperparams, make_guided_vector_env, train_rllib  # noqa: E402


@pytest.fixture(scope="module")
def rllib_run(tmp_path_factory):
    """One training iteration sampled in the training process (no env runner actors)."""
    config = load_rllib_hyperparams()
    config.update(envs_per_runner=8, rollout_fragment_length=16, minibatch_size=64, n_epochs=1)
    return train_rllib(config, tmp_path_factory.mktemp("rllib") / "run", seed=3, total_timesteps=128, env_runners=0,
                       progress_bar=False, verbose=0)


def test_one_iteration_writes_a_run_folder_that_records_what_ran(rllib_run):
    record = yaml.safe_load((rllib_run / "config.yml").read_text())
    assert record["algorithm"] == "RLlibPPO" and record["env_runners"] == 0
    assert record["trained_timesteps"] >= 128 and record["versions"]["ray"]
    assert (rllib_run / "rllib_module" / "metadata.json").exists()


def test_the_rllib_agent_flies_through_the_action_layer_in_any_tier(rllib_run):
    for keywords in ({}, {"tier": "cluttered"}):
        env = gym.make_vec("DroneRad-v7", num_envs=3, vectorization_mode="vector_entry_point", **keywords)
        obs, _ = env.reset(seed=2)
        agent = PPOAgent.load(env, rllib_run)
        action, _ = agent.predict(obs)
        assert action.shape == (3, 2) and np.all(np.abs(action) <= 1.0)
        obs, *_ = env.step(action)
        np.testing.assert_array_equal(agent.predict(obs)[0], agent.predict(obs)[0])  # deterministic


def test_the_env_creator_builds_the_batched_env_behind_the_action_layer():
    env = make_guided_vector_env({"num_envs": 4, "tier": "weak", "guidance": {"max_accel": 4.0}})
    assert env.num_envs == 4 and env.unwrapped.config.tier == "weak"
    assert env.layer.settings.max_accel == 4.0
    env.reset(seed=0)
    env.step(np.zeros((4, 2), dtype=np.float32))


def test_a_run_folder_without_its_module_is_refused(rllib_run, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(rllib_run, run)
    shutil.rmtree(run / "rllib_module")
    with pytest.raises(ValueError, match="rllib_module"):
        PPOAgent.load(gym.make("DroneRad-v7"), run)
    (run / "rllib_module").mkdir()
    with pytest.raises(ValueError, match="RLModule"):
        PPOAgent.load(gym.make("DroneRad-v7"), run)


def test_bad_rllib_hyperparameters_are_named(tmp_path):
    path = tmp_path / "h.yml"
    path.write_text(yaml.safe_dump({"DroneRad-v7": {"n_timesteps": 10}}))
    with pytest.raises(ValueError, match="lack"):
        load_rllib_hyperparams(path=path)
    good = yaml.safe_load(RLLIB_HYPERPARAMS.read_text())
    good["DroneRad-v7"]["env_kwargs"] = {"tier": "nonsense"}
    path.write_text(yaml.safe_dump(good))
    with pytest.raises(ValueError, match="tier"):
        load_rllib_hyperparams(path=path)


@pytest.mark.filterwarnings("ignore:.*already in registry")  # (RLlib registers its env wrapper again at a second build)
def test_a_run_into_an_sb3_run_folder_replaces_its_files_says_so_and_loads(tmp_path, capsys):
    """The RLlib engine wrote straight into the folder: an sb3 run's model.zip and normalizer.npz
    were left beside its config.yml, and neither run loaded. It stages its run as the sb3 engine
    does and replaces the earlier run's files, saying how many; an iteration in which no episode
    has finished says so, not ``mean episode return nan``."""
    import shutil

    from agents.agent import SHIPPED_CHECKPOINT

    run = tmp_path / "run"
    shutil.copytree(SHIPPED_CHECKPOINT, run)
    (run / "notes.txt").write_text("mine")
    config = load_rllib_hyperparams()
    config.update(envs_per_runner=8, rollout_fragment_length=16, minibatch_size=64, n_epochs=1)
    train_rllib(config, run, seed=3, total_timesteps=128, env_runners=0, progress_bar=False, verbose=1)
    out = capsys.readouterr().out
    assert f"replaced 3 files of an earlier run in {run}/" in out
    assert "128 steps: no episode has finished yet" in out and "nan" not in out  # (128 steps end no episode)
    assert sorted(p.name for p in run.iterdir()) == ["config.yml", "notes.txt", "rllib_module"]
    assert yaml.safe_load((run / "config.yml").read_text())["episode_return_mean"] == []
    env = gym.make_vec("DroneRad-v7", num_envs=2, vectorization_mode="vector_entry_point")
    obs, _ = env.reset(seed=0)
    assert PPOAgent.load(env, run).predict(obs)[0].shape == (2, 2)
    shutil.copytree(SHIPPED_CHECKPOINT, run, dirs_exist_ok=True)  # (an sb3 run back over it: the module goes)
    from agents.train import make_staging, move_run_into_place

    staging = make_staging(run)
    for name in ("model.zip", "normalizer.npz", "config.yml"):
        shutil.copy(SHIPPED_CHECKPOINT / name, staging / name)
    move_run_into_place(staging, run)
    assert sorted(p.name for p in run.iterdir()) == ["config.yml", "model.zip", "normalizer.npz", "notes.txt"]


def test_results_json_hashes_every_file_of_the_rllib_module(rllib_run):
    """The checkpoint record hashed model.zip and normalizer.npz only, so an RLlib run's model was
    not identified: it hashes every file the agent loads, by its path in the run folder, sorted."""
    import hashlib

    from agents.evaluation.tables import _checkpoint_record

    digests = _checkpoint_record(rllib_run)["sha256"]
    module = sorted(p.relative_to(rllib_run).as_posix() for p in (rllib_run / "rllib_module").rglob("*") if p.is_file())
    assert list(digests) == sorted(["config.yml", *module]) and len(module) >= 2
    assert all(digests[name] == hashlib.sha256((rllib_run / name).read_bytes()).hexdigest() for name in digests)
