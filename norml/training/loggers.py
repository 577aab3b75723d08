"""Where metrics rows go besides metrics.jsonl: TensorBoard event files and Weights & Biases."""

from __future__ import annotations

import secrets
from pathlib import Path

from norml.config import TrainConfig
from norml.fsutil import write_text_atomic

# TensorBoard groups (the part before the slash); anything else goes under "other/"
_GROUPS = {
    "pre_return": "returns/train_pre_adaptation",
    "post_return": "returns/train_post_adaptation",
    "eval_pre_return": "returns/heldout_pre_adaptation",
    "eval_post_return": "returns/heldout_post_adaptation",
    "eval_pre_return_ci95": "returns/heldout_pre_adaptation_ci95",
    "eval_post_return_ci95": "returns/heldout_post_adaptation_ci95",
    "outer_loss": "loss/outer",
    "grad_norm": "loss/meta_gradient_norm",
    "inner_lr_norm": "parameters/inner_lr_norm",
    "offset_norm": "parameters/offset_norm",
    "log_std": "parameters/log_std",
    "env_steps_per_second": "speed/env_steps_per_second",
    "time_per_iteration": "timing/seconds_per_iteration",
    "time_sampling": "timing/sampling_seconds",
    "time_adaptation": "timing/adaptation_seconds",
    "time_outer_update": "timing/outer_update_seconds",
}
_NOT_SCALARS = {"iteration", "env_steps", "wall_time"}


class TensorBoardLogger:
    """Scalars of every row, at step = iteration, in `run_dir/tensorboard/`."""

    def __init__(self, run_dir: Path):
        from tensorboardX import SummaryWriter

        self.writer = SummaryWriter(str(run_dir / "tensorboard"), flush_secs=30)

    def log(self, row: dict) -> None:
        """Write the numeric scalars of metrics `row` and its env_steps at step `row["iteration"]`."""
        step = row["iteration"]
        for key, value in row.items():
            if key not in _NOT_SCALARS and isinstance(value, (int, float)) and not isinstance(value, bool):
                self.writer.add_scalar(_GROUPS.get(key, "other/" + key), value, step, walltime=None)
        self.writer.add_scalar("speed/env_steps", row["env_steps"], step)

    def close(self) -> None:
        """Flush and close the event files."""
        self.writer.close()


WANDB_ID_FILE = "wandb_id"


def wandb_run_id(run_dir: Path) -> str:
    """The run directory's W&B run id: made once, kept in RUN_DIR/wandb_id, so that `--resume`
    continues the same W&B run instead of opening a new one."""
    path = run_dir / WANDB_ID_FILE
    if path.is_file():
        return path.read_text().strip()
    run_id = secrets.token_hex(8)
    write_text_atomic(path, run_id + "\n")
    return run_id


class WandbLogger:
    """Rows to a Weights & Biases run (only when `wandb_project` is set and wandb is installed)."""

    def __init__(self, run_dir: Path, config: TrainConfig):
        try:
            import wandb
        except ImportError:
            raise ImportError("wandb_project is set but Weights & Biases is not installed: pip install wandb") from None
        self.run = wandb.init(
            project=config.wandb_project,
            config=config.to_dict(),
            dir=str(run_dir),
            name=run_dir.name,
            id=wandb_run_id(run_dir),
            resume="allow",
        )

    def log(self, row: dict) -> None:
        """Send metrics `row` to the W&B run at step `row["iteration"]`."""
        self.run.log({_GROUPS.get(k, k): v for k, v in row.items() if k != "iteration"}, step=row["iteration"])

    def close(self) -> None:
        """Finish the W&B run."""
        self.run.finish()


def make_loggers(run_dir: Path | None, config: TrainConfig) -> list[TensorBoardLogger | WandbLogger]:
    """The loggers `config` asks for (`tensorboard`, `wandb_project`) writing in `run_dir`;
    none when `run_dir` is None."""
    if run_dir is None:
        return []
    loggers: list[TensorBoardLogger | WandbLogger] = []
    if config.tensorboard:
        loggers.append(TensorBoardLogger(run_dir))
    if config.wandb_project:
        loggers.append(WandbLogger(run_dir, config))
    return loggers


def is_timing_key(key: str) -> bool:
    """Fields that measure time (they differ between otherwise identical runs)."""
    return key == "wall_time" or key.startswith("time_") or key == "env_steps_per_second"
