"""The `norml` command line: outputs, help, and one-line errors with exit code 2."""

import json
import os
import subprocess
import sys

import pytest

from norml.cli import main


def run_cli(args, capsys):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.slow
def test_train_writes_resolved_config_and_metrics(tmp_path, capsys):
    out = tmp_path / "run"
    code, stdout, _ = run_cli(
        [
            "train",
            "--env",
            "point-shaped",
            "--algo",
            "maml",
            "--iterations",
            "4",
            "--seed",
            "3",
            "--out",
            str(out),
            "--num-tasks",
            "2",
            "--rollouts-per-task",
            "3",
            "--quiet",
        ],
        capsys,
    )
    assert code == 0
    config = json.loads((out / "config.json").read_text())["config"]
    assert config["seed"] == 3 and config["iterations"] == 4 and config["num_tasks"] == 2
    assert config["inner_lr_type"] == "per_parameter" and config["outer_lr"] == 7e-3  # the maml preset
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]
    for key in ("pre_return", "post_return", "env_steps", "wall_time"):
        assert all(isinstance(r[key], (int, float)) for r in rows)
    assert "post_return" in stdout and "done:" in stdout
    # the summary leads with the final held-out evaluation (the end of training evaluates)
    final = rows[-1]
    assert f"held-out pre {final['eval_pre_return']:.4f}, post {final['eval_post_return']:.4f}" in stdout


@pytest.mark.slow
def test_config_file_then_command_line_overrides(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("num_tasks = 2\nrollouts_per_task = 2\npolicy_hidden = [8]\nouter_lr = 0.5\n")
    out = tmp_path / "run"
    code, _, err = run_cli(
        [
            "train",
            "--env",
            "point-sparse",
            "--algo",
            "norml",
            "--iterations",
            "1",
            "--config",
            str(cfg),
            "--outer-lr",
            "0.01",
            "--horizon",
            "5",
            "--out",
            str(out),
            "--quiet",
        ],
        capsys,
    )
    assert code == 0, err
    config = json.loads((out / "config.json").read_text())["config"]
    assert config["policy_hidden"] == [8] and config["outer_lr"] == 0.01 and config["horizon"] == 5


@pytest.mark.parametrize(
    "args, message",
    [
        (["train", "--env", "moon", "--algo", "norml"], "unknown env 'moon'"),
        (["train", "--env", "point-shaped", "--algo", "reptile"], "unknown algorithm 'reptile'"),
        (["train", "--env", "point-shaped", "--algo", "norml", "--outer-lr", "-1"], "outer_lr must be > 0"),
        (["train", "--env", "point-shaped", "--algo", "norml", "--outer-lr", "nan"], "outer_lr must be finite"),
        (["train", "--env", "point-shaped", "--algo", "norml", "--horizon", "0"], "horizon must be >= 1"),
        (
            ["train", "--env", "point-shaped", "--algo", "norml", "--rollouts-per-task", "0"],
            "rollouts_per_task must be >= 1",
        ),
        (
            ["train", "--env", "point-shaped", "--algo", "norml", "--num-tasks", "ten"],
            "invalid value 'ten' for num_tasks",
        ),
        (
            ["train", "--env", "point-shaped", "--algo", "norml", "--inner-lr-type", "meta"],
            "invalid value 'meta' for inner_lr_type",
        ),
        (["train", "--env", "point-shaped", "--algo", "dr", "--inner-lr-init", "0.1"], "takes no inner step"),
        (
            ["train", "--env", "point-shaped", "--algo", "dr", "--presampling-weight", "1"],
            "presampling_weight must be 0",
        ),
        (
            ["train", "--env", "point-shaped", "--algo", "norml", "--presampling-weight", "-1"],
            "presampling_weight must be >= 0",
        ),
        (["train", "--env", "point-shaped", "--algo", "norml", "--ppo-minibatches", "3"], "must divide num_tasks"),
        (["train", "--env", "point-shaped", "--algo", "norml", "--no-such-field", "1"], "unrecognized arguments"),
        (["train", "--env", "point-shaped"], "train needs --env and --algo"),
        # an abbreviation is no flag: --lr is not taken as --lr-schedule
        (["train", "--env", "point-shaped", "--algo", "norml", "--lr", "1e-3"], "unrecognized arguments: --lr"),
        (
            ["train", "--env", "hopper-reverse", "--algo", "dr", "--single-task", "2"],
            "single_task must be -1 (every task) or a held-out task 0..1",
        ),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(args, message, capsys, tmp_path):
    code, _, err = run_cli(args + ["--out", str(tmp_path / "never")], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("norml: error:") and message in lines[0], err
    assert not (tmp_path / "never").exists()


def test_bad_config_files_are_refused(tmp_path, capsys):
    cases = {
        "unknown.json": '{"outer_lr": 0.1, "learning_rate": 3}',
        "broken.json": '{"outer_lr": ',
        "list.json": "[1, 2]",
        "type.toml": 'horizon = "long"\n',
    }
    expected = {
        "unknown.json": "unknown config field 'learning_rate'",
        "broken.json": "not valid JSON",
        "list.json": "must hold an object",
        "type.toml": "invalid value 'long' for horizon",
    }
    for name, text in cases.items():
        (tmp_path / name).write_text(text)
        code, _, err = run_cli(
            ["train", "--env", "point-shaped", "--algo", "norml", "--config", str(tmp_path / name)], capsys
        )
        assert code == 2 and expected[name] in err, (name, err)
    code, _, err = run_cli(
        ["train", "--env", "point-shaped", "--algo", "norml", "--config", str(tmp_path / "missing.json")], capsys
    )
    assert code == 2 and "cannot read config file" in err


@pytest.mark.slow
def test_network_variants_overlay_the_preset(tmp_path, capsys):
    out = tmp_path / "run"
    code, _, err = run_cli(
        [
            "train",
            "--env",
            "point-shaped",
            "--algo",
            "norml",
            "--network",
            "reference",
            "--iterations",
            "1",
            "--num-tasks",
            "2",
            "--rollouts-per-task",
            "2",
            "--out",
            str(out),
            "--quiet",
        ],
        capsys,
    )
    assert code == 0, err
    config = json.loads((out / "config.json").read_text())["config"]
    assert config["shared_log_std"] is True and config["advantage_activation"] == "tanh"
    assert config["inner_lr_init"] == 10.0  # the preset's hyperparameters stay
    code, _, err = run_cli(["train", "--env", "point-shaped", "--algo", "norml", "--network", "big"], capsys)
    assert code == 2 and "invalid choice: 'big'" in err


def test_an_unusable_output_directory_is_refused(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("keep me")
    for out in (blocker, blocker / "sub"):
        code, _, err = run_cli(["train", "--env", "point-shaped", "--algo", "norml", "--out", str(out)], capsys)
        assert code == 2 and ("is not a directory" in err or "cannot write to output directory" in err), err
    assert blocker.read_text() == "keep me"


def test_existing_run_is_not_overwritten_without_force(tmp_path, capsys):
    out = tmp_path / "run"
    args = [
        "train",
        "--env",
        "point-shaped",
        "--algo",
        "norml",
        "--iterations",
        "1",
        "--num-tasks",
        "2",
        "--rollouts-per-task",
        "2",
        "--out",
        str(out),
        "--quiet",
    ]
    assert run_cli(args, capsys)[0] == 0

    def snapshot():
        return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}

    before = snapshot()
    code, _, err = run_cli(args + ["--seed", "5"], capsys)
    assert code == 2 and "already holds a run" in err
    assert snapshot() == before
    assert run_cli(args + ["--seed", "5", "--force"], capsys)[0] == 0
    assert json.loads((out / "config.json").read_text())["config"]["seed"] == 5


def test_help_lists_envs_algorithms_and_fields(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    top = capsys.readouterr().out
    for name in ("point-shaped", "point-sparse", "dr", "maml", "maml-offset", "maml-laf", "norml", "NoRML w/o LAF"):
        assert name in top
    with pytest.raises(SystemExit):
        main(["eval", "--help"])
    assert "--rollouts" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = capsys.readouterr().out
    for name in ("inner_lr_type", "ppo_epochs", "first_order", "log_std_init", "--iterations", "--seed", "--out"):
        assert name in text


def test_console_entry_point_runs_as_a_module():
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run(
        [sys.executable, "-m", "norml", "train", "--env", "nowhere", "--algo", "norml"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 2
    names = ", ".join(__import__("norml.envs", fromlist=["names"]).names())
    assert proc.stderr.strip() == f"norml: error: unknown env 'nowhere'; choose one of: {names} (or MODULE:NAME)"
    assert "Traceback" not in proc.stderr


def _subcommands():
    import argparse

    from norml.cli import build_parser

    (action,) = (a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def test_every_subcommand_dispatches_through_its_func_default():
    commands = _subcommands()
    assert {"train", "presets", "eval", "adapt", "rollout", "experiment", "figures", "claims", "sweep"} <= set(commands)
    for name, parser in commands.items():
        assert callable(parser.get_default("func")), name


def test_an_error_from_any_command_is_one_line_with_its_exit_code(monkeypatch, capsys):
    from norml.cli import presets
    from norml.errors import NonFiniteError, NormlError
    from norml.run_dir import CheckpointError

    cases = (
        (NormlError("bad input, and how to fix it"), 2),
        (CheckpointError("no checkpoint in 'x'"), 2),  # a lower layer's error, caught by main alone
        (NonFiniteError("outer_loss is nan at iteration 3"), 3),
    )
    for error, code in cases:

        def fail(args, error=error):
            raise error

        monkeypatch.setattr(presets, "run", fail)  # the func that `presets` dispatches to
        assert run_cli(["presets"], capsys) == (code, "", f"norml: error: {error}\n")


def test_user_facing_errors_are_norml_errors_and_value_errors():
    from norml.cli.common import CliError
    from norml.deploy import DeployError
    from norml.errors import ConfigError, NonFiniteError, NormlError, UnknownEnvError
    from norml.figures import FiguresError
    from norml.run_dir import CheckpointError, RunDirError
    from norml.sweep import SweepError

    user_errors = (ConfigError, UnknownEnvError, CheckpointError, RunDirError, DeployError, FiguresError)
    for cls in (*user_errors, SweepError):
        assert issubclass(cls, NormlError) and issubclass(cls, ValueError), cls
    assert issubclass(CliError, NormlError)
    assert not issubclass(NonFiniteError, NormlError)  # exit code 3, not a usage error


def test_no_module_below_the_command_line_imports_it():
    import ast
    from pathlib import Path

    import norml

    root = Path(norml.__file__).parent
    offenders = []
    for path in root.rglob("*.py"):
        if path.relative_to(root).parts[0] in ("cli", "__main__.py"):  # the command line, and python -m norml
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                assert node.level == 0, f"{path}:{node.lineno}: a relative import"
                names = [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names]
            if any(n == "norml.cli" or n.startswith("norml.cli.") for n in names):
                offenders.append(f"{path.relative_to(root)}:{node.lineno}")
    assert offenders == []


def test_version_and_a_missing_run_directory(capsys, tmp_path):
    from norml import __version__

    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0 and capsys.readouterr().out.strip() == f"norml {__version__}"
    code, _, err = run_cli(["eval", str(tmp_path / "nowhere")], capsys)
    assert code == 2 and f"run directory '{tmp_path / 'nowhere'}' does not exist" in err
