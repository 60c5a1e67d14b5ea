"""agents.train: a short training run records what ran and reloads; tensorboard without its extra is named."""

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
    env = Monitor(gym.make("DroneRad-v5"))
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
    path.write_text(yaml.safe_dump({"DroneRad-v5": dict(config, guidance={**config["guidance"], "max_acel": 5.0})}))
    with pytest.raises(ValueError, match=r"unknown guidance settings \['max_acel'\]"):
        training.load_hyperparams(path=path)
    path.write_text(yaml.safe_dump({"DroneRad-v5": dict(config, n_steps="many")}))
    with pytest.raises(ValueError, match="hyperparameter n_steps must be a whole number"):
        training.load_hyperparams(path=path)


def test_hyperparameters_for_an_observation_the_training_cannot_read_are_refused(tmp_path):
    from agents import train as training

    config = training.load_hyperparams()
    path = tmp_path / "ppo.yml"
    path.write_text(yaml.safe_dump({"DroneRad-v5": dict(config, env_kwargs={"observation": "belief_map"})}))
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
    text = yaml.safe_dump({"DroneRad-v5": dict(config, **{key: "VALUE"})}).replace("'VALUE'", str(value).lower())
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        training.load_hyperparams(path=path)
