import os

# Headless pygame for the "human" render mode in tests.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from baselines.ilqr import ILQRSettings  # noqa: E402
from helpers import plan  # noqa: E402


# -- the iLQR tests' fixtures (test_ilqr, test_guesses) ------------------------------------------------------


@pytest.fixture(scope="module")
def settings():
    return ILQRSettings.paper_high_cost()


@pytest.fixture(scope="module")
def dynamics(settings):
    return settings.make_dynamics()


@pytest.fixture(scope="module")
def paper_plan(settings):
    """The paper case: from rest on the ground at (0, 0) to (5, 5), cold from the tracking guess."""
    return plan(settings, np.zeros(6))


# -- a short PPO run (test_train, test_agent): trained once per test worker, shared by both --------------------


@pytest.fixture(scope="session")
def short_run(tmp_path_factory):
    """A run folder from a few thousand PPO steps on a two-group mixture."""
    from agents.train import load_hyperparams, train

    config = load_hyperparams()
    config.update(n_envs=8, n_steps=64, batch_size=128, n_epochs=1, policy_kwargs={"net_arch": [16, 16]},
                  mixture=[{"share": 1, "keywords": {}}, {"share": 1, "keywords": {"tier": "weak"}}])
    config["eval"] = {"every_timesteps": 100_000, "episodes": 2}
    return train(config, tmp_path_factory.mktemp("run"), seed=3, total_timesteps=1500, progress_bar=False, verbose=0)
