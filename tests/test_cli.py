"""agents.cli, the drone-rad command line: one-line errors and exit code 2, --version and --help, train's defaults."""

import pytest

import drone_rad_env
from agents.cli import main


@pytest.mark.parametrize("arguments, message", [
    (["--policy", "no_such_module_here:make"], "no_such_module_here"),
    (["--policy", "test_evaluation:Nothing"], "test_evaluation.Nothing"),
    (["--policies", "LQR"], "unknown policy 'LQR'"),
    (["--conditions", "hard"], "unknown condition"),
    (["--episodes", "0"], "episodes"),
    (["--checkpoint", "runs/nowhere"], "PPO is not among the policies"),  # not silently unused
])
def test_compare_errors_are_one_line_and_exit_code_2(tmp_path, capsys, arguments, message):
    code = main(["compare", "--policies", "PD", "--conditions", "paper", "--output", str(tmp_path), "--no-progress",
                 *arguments])
    error = capsys.readouterr().err
    assert code == 2 and message in error and error.count("\n") == 1 and error.startswith("drone-rad compare: ")


def test_an_output_that_is_a_file_is_named_and_an_interrupt_ends_in_one_line(tmp_path, capsys, monkeypatch):
    afile = tmp_path / "afile"
    afile.write_text("")
    for command in (["compare", "--policies", "PD", "--conditions", "paper", "--no-progress"], ["paper"],
                    ["calibration", "--synthetic", "1", "--seeds", "0", "--num-envs", "1", "--steps", "1", "--no-progress"]):
        code = main([*command, "--output", str(afile)])
        error = capsys.readouterr().err
        assert code == 2 and f"drone-rad {command[0]}: the output {afile} is a file; give a folder" in error, error

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("agents.evaluation.compare.run_chunk", interrupted)
    code = main(["compare", "--policies", "PD", "--conditions", "paper", "--output", str(tmp_path / "out"), "--no-progress"])
    error = capsys.readouterr().err
    assert code == 130 and error.strip() == "drone-rad compare: interrupted; an earlier run's files in the output folder are as they were"
    assert not (tmp_path / "out").exists()  # (a folder that was not there before is not left behind)


def test_a_bad_ray_worker_count_is_refused_before_anything_is_made(tmp_path, capsys):
    output = tmp_path / "out"
    code = main(["compare", "--policies", "PD", "--conditions", "paper", "--output", str(output), "--no-progress",
                 "--ray", "--ray-workers", "-3"])
    error = capsys.readouterr().err
    assert code == 2 and "ray workers must be an integer >= 1, got -3" in error and not output.exists()


def test_version_and_help_have_no_restructuredtext(capsys):
    from drone_rad_env.__main__ import main as drone_rad_env_main

    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out.strip() == f"drone-rad {drone_rad_env.__version__} (DroneRad-v7)"
    for run, command in ((main, []), (main, ["compare"]), (main, ["paper"]), (main, ["train"]), (main, ["calibration"]), (drone_rad_env_main, [])):
        with pytest.raises(SystemExit):
            run([*command, "--help"])
        text = capsys.readouterr().out
        assert "``" not in text and ":func:" not in text and ":class:" not in text


def test_train_reports_its_progress_by_default():
    from agents.cli import build_parser

    assert build_parser().parse_args(["train"]).verbose == 1
    assert build_parser().parse_args(["train", "--verbose", "0"]).verbose == 0


@pytest.mark.parametrize("command", [
    ["paper"],
    ["compare", "--policies", "PD", "--conditions", "paper", "--no-progress", "--no-gif"],
    ["train", "--timesteps", "1", "--no-progress"],
    ["calibration", "--synthetic", "1", "--seeds", "1", "--num-envs", "1", "--steps", "1", "--no-progress"],
])
def test_an_output_folder_under_a_regular_file_is_a_one_line_error(tmp_path, capsys, command):
    regular = tmp_path / "a_file"
    regular.write_text("")
    code = main([*command, "--output", str(regular / "out")])
    error = capsys.readouterr().err
    assert code == 2 and error.startswith(f"drone-rad {command[0]}: ") and error.count("\n") == 1
    assert str(regular / "out") in error and "Not a directory" in error


@pytest.mark.parametrize("arguments, message", [
    (["--timesteps", "-5"], "total_timesteps (--timesteps) must be a whole number >= 1"),
    (["--timesteps", "0"], "total_timesteps (--timesteps) must be a whole number >= 1"),
    (["--n-envs", "0"], "n_envs must be a whole number >= 1"),
    (["--n-envs", "-1"], "n_envs must be a whole number >= 1"),
    (["--engine", "rllib", "--n-envs", "0"], "--n-envs and --tensorboard are options of the sb3 engine"),
    (["--env", "DroneRad-v9"], "env_id must be one of the registered DroneRad ids"),
    (["--env", "CartPole-v1"], "env_id must be one of the registered DroneRad ids"),
    (["--seed", "-1"], "--seed must be from 0 to 2**32 - 1, got -1"),
    (["--seed", str(2**32)], "--seed must be from 0 to 2**32 - 1"),
])
def test_train_refuses_a_bad_budget_before_it_writes_anything(tmp_path, capsys, arguments, message):
    output = tmp_path / "run"
    code = main(["train", "--no-progress", "--output", str(output), *arguments])
    error = capsys.readouterr().err
    assert code == 2 and message in error and error.count("\n") == 1 and not output.exists()


@pytest.mark.parametrize("engine", ["sb3", "rllib"])
def test_train_into_a_file_is_refused_up_front_as_the_other_commands_refuse_it(tmp_path, capsys, monkeypatch, engine):
    """train said only "File exists", and only once it had built the envs and the model."""
    if engine == "rllib":
        pytest.importorskip("ray.rllib")

    def built(*args, **kwargs):
        raise AssertionError("the envs were built before the output was checked")

    monkeypatch.setattr("agents.train.make_training_env", built)
    monkeypatch.setattr("agents.rllib._algorithm_config", built)
    afile = tmp_path / "afile"
    afile.write_text("")
    code = main(["train", "--engine", engine, "--timesteps", "1", "--no-progress", "--output", str(afile)])
    error = capsys.readouterr().err
    assert code == 2 and error == f"drone-rad train: the output {afile} is a file; give a folder (it is made if it does not exist)\n"
    assert afile.read_text() == ""
