"""agents.train: a short training run records what ran and reloads; tensorboard without its extra is named."""

import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import drone_rad_env  # noqa: F401 (registers the ids)
from agents.agent import PPOAgent


def test_short_training_run_records_what_ran_and_reloads(short_run):
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    for name in ("model.zip", "normalizer.npz", "config.yml", "eval/evaluations.npz"):
        assert (short_run / name).exists(), name
    record = yaml.safe_load((short_run / "config.yml").read_text())
    assert record["n_timesteps"] == 1500 and record["trained_timesteps"] == 1536  # three whole rollouts of 8 x 64
    assert record["eval"]["every_timesteps"] <= 512  # scaled to the budget: evaluations happened
    assert len(record["eval_success_rate"]) >= 2
    assert 0.0 <= record["final_success_rate"] <= 1.0  # the saved model's, after the last update
    env = Monitor(gym.make("DroneRad-v7"))
    agent = PPOAgent.load(env, short_run)
    obs, _ = env.reset(seed=0)
    action, _ = agent.predict(obs)
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
    rewards, lengths = evaluate_policy(agent, env, n_eval_episodes=2, return_episode_rewards=True)
    assert len(rewards) == 2


def test_training_with_tensorboard_but_without_it_installed_names_the_extra(monkeypatch, tmp_path):
    import importlib.util

    from agents import train as training

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "tensorboard" else real(name, *a))
    with pytest.raises(ValueError, match=r"drone-rad\[tensorboard\]"):
        training.train(training.load_hyperparams(), tmp_path, total_timesteps=10, tensorboard=True)


@pytest.mark.parametrize("normalize", [{"norm_obs": 1}, {"norm_reward": "no"}, {"clip_obs": -1.0}, 3])
def test_a_normalize_section_that_loading_would_refuse_stops_training_before_it_runs(tmp_path, normalize):
    from agents import train as training

    config = dict(training.load_hyperparams(), normalize=normalize)
    with pytest.raises(ValueError, match="normalize"):
        training.train(config, tmp_path, total_timesteps=10)
    assert not (tmp_path / "model.zip").exists()


def test_hyperparameters_with_an_unknown_guidance_setting_are_refused_naming_it(tmp_path):
    from agents import train as training

    config = training.load_hyperparams()
    path = tmp_path / "ppo.yml"
    path.write_text(yaml.safe_dump({"DroneRad-v7": dict(config, guidance={**config["guidance"], "max_acel": 5.0})}))
    with pytest.raises(ValueError, match=r"unknown guidance settings \['max_acel'\]"):
        training.load_hyperparams(path=path)
    path.write_text(yaml.safe_dump({"DroneRad-v7": dict(config, n_steps="many")}))
    with pytest.raises(ValueError, match="hyperparameter n_steps must be a whole number"):
        training.load_hyperparams(path=path)


def test_hyperparameters_for_an_observation_the_training_cannot_read_are_refused(tmp_path):
    from agents import train as training

    config = training.load_hyperparams()
    path = tmp_path / "ppo.yml"
    path.write_text(yaml.safe_dump({"DroneRad-v7": dict(config, env_kwargs={"observation": "belief_map"})}))
    with pytest.raises(ValueError, match="observation: features"):
        training.load_hyperparams(path=path)


@pytest.mark.parametrize("key, value, message", [
    ("n_timesteps", ".inf", "n_timesteps must be a whole number"),  # YAML's infinity: was an OverflowError
    ("n_envs", True, "n_envs must be a whole number"),
    ("learning_rate", ".nan", "learning_rate must be a finite number"),
    ("gamma", True, "gamma must be a finite number"),
])
def test_hyperparameters_that_are_not_finite_numbers_are_refused_naming_them(tmp_path, key, value, message):
    from agents import train as training

    config = training.load_hyperparams()
    path = tmp_path / "ppo.yml"
    text = yaml.safe_dump({"DroneRad-v7": dict(config, **{key: "VALUE"})}).replace("'VALUE'", str(value).lower())
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        training.load_hyperparams(path=path)


@pytest.mark.parametrize("changes, message", [
    ({"gamma": 7.0}, r"gamma must lie in \(0.0, 1.0\]"),  # (trained, before)
    ({"gamma": 0.0}, r"gamma must lie in \(0.0, 1.0\]"),
    ({"gae_lambda": -0.1}, r"gae_lambda must lie in \[0.0, 1.0\]"),
    ({"clip_range": 0.0}, "clip_range must lie in"),
    ({"learning_rate": -1e-3}, "learning_rate must lie in"),
    ({"torch_threads": 0}, "torch_threads must be a whole number >= 1"),  # (torch's RuntimeError, before)
    ({"policy_kwargs": {"net_arch": [-5]}}, "net_arch must be a whole number >= 1"),  # (a negative tensor size)
    ({"policy_kwargs": {"net_arch": {"pi": [64], "vf": [0]}}}, "net_arch must be a whole number >= 1"),
    ({"policy_kwargs": {"net_arch": "big"}}, "net_arch must be a list of layer widths"),
    ({"eval": {"every_timesteps": 1000, "episodes": 0}}, "eval.episodes must be a whole number >= 1"),
    ({"eval": {"every_timesteps": "xyz", "episodes": 4}}, "eval.every_timesteps must be a whole number"),
    ({"eval": [1, 2]}, "eval must be a mapping"),
    ({"eval": {"every_timesteps": 1000, "episode": 4}}, "eval must be a mapping of every_timesteps and episodes"),
    ({"ent_coeff": 0.5}, r"unknown keys \['ent_coeff'\]"),  # (a misspelt key trained on the default)
    ({"normalize": {"norm_reward_typo": False}}, r"normalize has unknown keys \['norm_reward_typo'\]"),
    ({"mixture": [{"share": 0.5, "keyword": {"tier": "weak"}}]}, r"mixture group 0 has unknown keys \['keyword'\]"),
    ({"mixture": [{"share": "half", "keywords": {}}]}, "mixture group 0's share must be a finite number"),
    ({"mixture": [{"share": True, "keywords": {}}]}, "mixture group 0's share must be a finite number"),
    ({"mixture": [{"share": 1.0, "keywords": [1, 2]}]}, "mixture group 0's keywords must be a mapping"),
    ({"env_kwargs": [1]}, "env_kwargs must be a mapping"),
    ({"policy_kwargs": [1]}, "policy_kwargs must be a mapping"),
    ({"policy": "CnnPolicy"}, r"policy must be one of \['MlpPolicy', 'MlpLstmPolicy'\]"),
    ({"batch_size": 1}, r"batch_size must lie in \(1, inf\]"),
    ({"ent_coef": -0.1}, r"ent_coef must lie in \[0.0, inf\]"),
    ({"vf_coef": -1.0}, "vf_coef must lie in"),
    ({"n_envs": 3}, r"n_envs=3 gives no sub-environment to mixture group\(s\) \[3, 4\] of 5"),
    ({"mixture": [{"share": 1, "keywords": {}}, {"share": 1, "keywords": {"capture_radius": 0.3}}]},
     r"mixture group 1's capture_radius is 0.3, mixture group 0's 0.5"),  # (refused before it trains, not after)
])
def test_hyperparameters_out_of_their_range_are_refused_naming_them(tmp_path, changes, message):
    from agents import train as training

    config = training.load_hyperparams()
    path = tmp_path / "ppo.yml"
    path.write_text(yaml.safe_dump({"DroneRad-v7": dict(config, **changes)}))
    with pytest.raises(ValueError, match=message):
        training.load_hyperparams(path=path)


def test_a_run_folder_reused_keeps_none_of_the_earlier_runs_files_and_nothing_is_left_outside_it(tmp_path, monkeypatch):
    from agents import train as training

    config = training.load_hyperparams()
    config.update(n_envs=8, n_steps=64, batch_size=128, n_epochs=1, policy_kwargs={"net_arch": [16, 16]},
                  mixture=[{"share": 1, "keywords": {}}])
    config["eval"] = {"every_timesteps": 100_000, "episodes": 2}
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    (tmp_path / "run" / "checkpoints" / "model_999999_steps.zip").write_text("an earlier run's")
    (tmp_path / "run" / "notes.txt").write_text("mine")
    temp = tmp_path / "temp"  # (the process's temporary directory, where SB3's default logger makes a folder a run)
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    training.train(config, tmp_path / "run", seed=1, total_timesteps=512, progress_bar=False, verbose=0)
    assert not (tmp_path / "run" / "checkpoints" / "model_999999_steps.zip").exists()
    assert (tmp_path / "run" / "notes.txt").read_text() == "mine" and (tmp_path / "run" / "model.zip").is_file()
    # a run leaves nothing outside its folder (torch makes its own compiler cache, torchinductor_<user>, in the
    # temp dir the first time a process imports its compiler: torch's, not the run's, and not in every order of the tests)
    assert [path for path in temp.iterdir() if not path.name.startswith("torchinductor_")] == []



def test_a_run_on_raw_observations_has_no_normaliser_and_loads(tmp_path):
    """``norm_obs: false``: no statistics are written (a normaliser beside it is refused at load)."""
    import gymnasium as gym

    from agents import PPOAgent
    from agents import train as training

    config = training.load_hyperparams()
    config.update(n_envs=8, n_steps=64, batch_size=128, n_epochs=1, policy_kwargs={"net_arch": [16, 16]},
                  mixture=[{"share": 1, "keywords": {}}], normalize={"norm_obs": False})
    config["eval"] = {"every_timesteps": 100_000, "episodes": 2}
    training.train(config, tmp_path, seed=2, total_timesteps=512, progress_bar=False, verbose=0)
    assert not (tmp_path / "normalizer.npz").exists()
    PPOAgent.load(gym.make("DroneRad-v7"), tmp_path)


def test_a_training_checkpoint_loads_with_its_own_statistics(short_run, tmp_path):
    """``RUN/checkpoints/model_<N>_steps.zip`` runs as it was: its model, the statistics saved
    beside it and the run's config (it had neither a config nor statistics it could load)."""
    import shutil

    import gymnasium as gym

    from agents import PPOAgent
    from agents.agent import Normalizer

    checkpoints = sorted((short_run / "checkpoints").glob("model_*_steps.zip"))
    assert len(checkpoints) >= 2, checkpoints
    first = checkpoints[0]
    env = gym.make("DroneRad-v7")
    agent = PPOAgent.load(env, first)
    size = len(agent.features)
    own = Normalizer.load(first.with_name(first.name.replace("model_", "model_normalizer_").replace(".zip", ".npz")), size)
    np.testing.assert_array_equal(agent.normalizer.mean, own.mean)
    assert not np.array_equal(own.mean, Normalizer.load(short_run / "normalizer.npz", size).mean)  # not the final one's
    obs, _ = env.reset(seed=0)
    assert agent.predict(obs)[0].shape == (2,)
    run = tmp_path / "run"
    shutil.copytree(short_run, run)
    copy = run / "checkpoints" / first.name
    copy.with_name(first.name.replace("model_", "model_normalizer_").replace(".zip", ".npz")).unlink()
    with pytest.raises(ValueError, match=r"model_normalizer_\d+_steps.npz is missing"):
        PPOAgent.load(env, copy)


def test_hyperparameters_that_make_no_model_are_refused_naming_the_error(tmp_path):
    """SB3 and torch refuse some settings only when the model is built: that is a ``ValueError``
    too, before any rollout, not their own ``TypeError``."""
    from agents import train as training

    config = training.load_hyperparams()
    config.update(n_envs=8, batch_size=128, policy_kwargs={"net_arch": [16], "foo": 1})
    with pytest.raises(ValueError, match=r"the hyperparameters make no PPO model: TypeError: .*foo"):
        training.train(config, tmp_path, total_timesteps=10, progress_bar=False, verbose=0)
    assert not (tmp_path / "model.zip").exists()


def test_a_file_keyed_by_other_things_than_env_ids_is_named_not_a_type_error(tmp_path):
    from agents import train as training

    path = tmp_path / "ppo.yml"
    path.write_text("1: {}\nfoo: {}\n")
    with pytest.raises(ValueError, match=r"has no hyperparameters for 'DroneRad-v7'; it has \['1', 'foo'\]"):
        training.load_hyperparams(path=path)


def test_an_interrupted_run_leaves_the_earlier_run_whole_and_the_next_one_clears_it(tmp_path, monkeypatch):
    """A run trains into ``STAGING`` and is moved in once trained: interrupted after its first
    checkpoint, it has written nothing beside the earlier run's files; the next run removes it."""
    from agents import train as training

    config = training.load_hyperparams()
    config.update(n_envs=8, n_steps=64, batch_size=128, n_epochs=1, policy_kwargs={"net_arch": [16, 16]},
                  mixture=[{"share": 1, "keywords": {}}])
    config["eval"] = {"every_timesteps": 512, "episodes": 2}
    training.train(config, tmp_path, seed=1, total_timesteps=1024, progress_bar=False, verbose=0)
    before = {path.relative_to(tmp_path): path.read_bytes() for path in tmp_path.rglob("*") if path.is_file()}
    assert {str(p) for p in before} >= {"model.zip", "config.yml", "checkpoints/model_512_steps.zip"}

    save = training._RunCheckpoint._on_step

    def interrupted(self):
        done = save(self)
        if any(Path(self.save_path).glob("*.zip")):
            raise KeyboardInterrupt
        return done

    monkeypatch.setattr(training._RunCheckpoint, "_on_step", interrupted)
    with pytest.raises(KeyboardInterrupt):
        training.train(config, tmp_path, seed=2, total_timesteps=2048, progress_bar=False, verbose=0)
    after = {path.relative_to(tmp_path): path.read_bytes() for path in tmp_path.rglob("*")
             if path.is_file() and training.STAGING not in path.parts}
    assert after == before  # the earlier run, whole, and nothing of the interrupted one beside it
    monkeypatch.undo()
    training.train(config, tmp_path, seed=2, total_timesteps=1024, progress_bar=False, verbose=0)
    assert not (tmp_path / training.STAGING).exists()
    assert yaml.safe_load((tmp_path / "config.yml").read_text())["seed"] == 2


def test_every_mixture_group_gets_a_sub_environment_when_there_are_enough():
    """Largest remainders, ties to the group with fewer sub-environments: five groups share five
    envs one each; the shipped 128 and its evaluation's 64 split as they always did."""
    from agents import train as training

    config = training.load_hyperparams()
    assert [count for count, _ in training.mixture_groups(config, 5)] == [1, 1, 1, 1, 1]
    assert [count for count, _ in training.mixture_groups(config, 128)] == [45, 19, 26, 19, 19]
    assert [count for count, _ in training.mixture_groups(config, 64)] == [22, 10, 13, 10, 9]


def test_a_staging_folder_that_holds_other_files_is_not_deleted(tmp_path):
    from agents import train as training

    config = training.load_hyperparams()
    config.update(n_envs=8, n_steps=64, batch_size=128, n_epochs=1, policy_kwargs={"net_arch": [16, 16]},
                  mixture=[{"share": 1, "keywords": {}}])
    config["eval"] = {"every_timesteps": 512, "episodes": 2}
    mine = tmp_path / training.STAGING / "my_notes.txt"
    mine.parent.mkdir()
    mine.write_text("mine")
    with pytest.raises(ValueError, match=r"\.training is there and holds more than an interrupted run's files"):
        training.train(config, tmp_path, seed=1, total_timesteps=512, progress_bar=False, verbose=0)
    assert mine.read_text() == "mine"
    mine.unlink()
    (tmp_path / training.STAGING / "checkpoints").mkdir()
    (tmp_path / training.STAGING / "checkpoints" / "model_512_steps.zip").write_text("an interrupted run's")
    training.train(config, tmp_path, seed=1, total_timesteps=512, progress_bar=False, verbose=0)  # cleared, then trained
    assert not (tmp_path / training.STAGING).exists() and (tmp_path / "model.zip").is_file()
