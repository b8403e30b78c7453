"""What every training file does around its loop.

- ``parse_args(Args)``: tyro parses the command line into the ``Args`` dataclass, then
  ``check_args`` rejects impossible settings before any env or network is built. With
  ``--resume PATH``, every flag not given defaults to the value saved in that checkpoint. From then
  on the errors of ``dqn_core.errors`` print one line, ``error: ...``, and exit with code 2 (bad
  input) or 3 (training diverged) instead of a traceback.
- ``pick_device("auto" | "cpu" | "cuda" | "mps")``, ``seed_everything(seed, deterministic)``.
- ``make_run_dir(args, default_name)``: ``<output_dir>/<run_name>/`` with ``config.json`` (the
  args) inside; the default run name is ``<env>__<exp>__<seed>__<unix time>``.
- ``RunLogger``: TensorBoard scalars under ``<run>/tb`` and a compact progress line (step, SPS,
  epsilon, last episode return, last eval, ETA) refreshed at most a few times a second.
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import sys
import time
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch

from dqn_core.checkpoint import load_checkpoint
from dqn_core.errors import CheckpointError, TrainingDiverged, UsageError

T = TypeVar("T")


_EXIT_CODES = {UsageError: 2, CheckpointError: 2, TrainingDiverged: 3}


def _one_line_errors(kind, value, traceback) -> None:
    for error, code in _EXIT_CODES.items():
        if issubclass(kind, error):
            sys.stdout.flush()
            print(("\n" if sys.stdout.isatty() else "") + f"error: {value}", file=sys.stderr, flush=True)
            os._exit(code)  # after an uncaught exception, only _exit can choose the exit code
    sys.__excepthook__(kind, value, traceback)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def check_args(args: Any) -> None:
    """Raise UsageError for settings no run can use. Only checks the fields ``args`` has."""
    a = vars(args)

    def need(ok: bool, message: str) -> None:
        if not ok:
            raise UsageError(message)

    at_least_one = ("total_timesteps", "buffer_size", "batch_size", "train_frequency", "target_network_frequency",
                    "eval_episodes", "frame_stack")
    for name in at_least_one:
        if name in a:
            need(a[name] >= 1, f"{_flag(name)} must be >= 1, got {a[name]}")
    for name in ("eval_freq", "checkpoint_freq", "learning_starts"):
        if name in a:
            need(a[name] >= 0, f"{_flag(name)} must be >= 0 (0 turns it off), got {a[name]}")
    for name in ("gamma", "exploration_initial_eps", "exploration_final_eps", "exploration_fraction", "eval_epsilon"):
        if name in a:
            need(0.0 <= a[name] <= 1.0, f"{_flag(name)} must be in [0, 1], got {a[name]}")
    if "learning_rate" in a:
        need(a["learning_rate"] > 0, f"--learning-rate must be > 0, got {a['learning_rate']}")
    if "batch_size" in a and "buffer_size" in a:
        need(a["batch_size"] <= a["buffer_size"], f"--batch-size {a['batch_size']} is larger than "
             f"--buffer-size {a['buffer_size']}; lower one or raise the other")
    if "learning_starts" in a and "batch_size" in a:
        need(a["learning_starts"] >= a["batch_size"], f"--learning-starts {a['learning_starts']} is smaller than "
             f"--batch-size {a['batch_size']}: the first update needs a full batch in the buffer")
    if "learning_starts" in a and "total_timesteps" in a:
        need(a["learning_starts"] < a["total_timesteps"],
             f"--learning-starts {a['learning_starts']} leaves no training in --total-timesteps {a['total_timesteps']}")
    if a.get("swanlab"):
        raise UsageError("SwanLab logging is not built in; logs go to TensorBoard (<run>/tb); drop --swanlab")
    if a.get("optimize_memory_usage") is False:
        raise UsageError("the frame buffer always stores each frame once; --no-optimize-memory-usage is not offered")
    if "device" in a:
        need(a["device"] in ("auto", "cpu", "cuda", "mps") or a["device"].startswith("cuda:"),
             f"--device must be auto, cpu, cuda or mps, got {a['device']!r}")


def _resume_defaults(cls: type[T], argv: list[str]) -> T | None:
    """With --resume PATH on the command line, the checkpoint's saved args become the defaults."""
    path = next((argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--resume"), None)
    path = next((a.split("=", 1)[1] for a in argv if a.startswith("--resume=")), path)
    if path is None:
        return None
    saved = load_checkpoint(path)
    if "args" not in saved:
        raise CheckpointError(f"{path} is a model file, not a training checkpoint; resume from <run>/checkpoints/")
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: v for k, v in saved["args"].items() if k in names})


def parse_args(cls: type[T]) -> T:
    import tyro

    sys.excepthook = _one_line_errors
    args = tyro.cli(cls, default=_resume_defaults(cls, sys.argv[1:]))
    check_args(args)
    return args


def pick_device(name: str) -> torch.device:
    if name == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda")
        if getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
            return torch.device("mps")
        return torch.device("cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise UsageError("--device cuda was asked for but CUDA is not available; use --device cpu or auto")
    return torch.device(name)


def seed_everything(seed: int, deterministic: bool) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.backends.cudnn.deterministic = deterministic
    if deterministic:
        torch.backends.cudnn.benchmark = False


def make_run_dir(args: Any, default_name: str) -> Path:
    """Creates the run folder and writes config.json; fills in ``args.run_name`` if it was unset."""
    args.run_name = args.run_name or default_name
    run_dir = Path(args.output_dir) / args.run_name
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.json").write_text(json.dumps(dataclasses.asdict(args), indent=2) + "\n")
    except OSError as err:
        raise UsageError(f"cannot write the run folder {run_dir}: {err.strerror}; choose another --output-dir") \
            from None
    return run_dir


class RunLogger:
    """TensorBoard scalars plus a throttled one-line progress display."""

    def __init__(self, run_dir: Path, total_steps: int, start_step: int = 0, purge_step: int | None = None,
                 every_s: float = 0.25):
        if os.environ.get("DQN_PROGRESS_SECONDS"):  # tests and logs can ask for a given refresh
            every_s = float(os.environ["DQN_PROGRESS_SECONDS"])
        from torch.utils.tensorboard import SummaryWriter

        # purge_step drops events a killed run logged after the checkpoint it is resumed from
        self.writer = SummaryWriter(str(run_dir / "tb"), purge_step=purge_step)
        self.total_steps = total_steps
        self.tty = sys.stdout.isatty()
        self.every_s = every_s if self.tty or "DQN_PROGRESS_SECONDS" in os.environ else 10.0  # no flood in logs
        self.last_print = time.time()
        self.last_step = start_step
        self.last_return: float | None = None
        self.last_eval: float | None = None

    def scalar(self, name: str, value: float, step: int) -> None:
        self.writer.add_scalar(name, value, step)

    def episode(self, step: int, episode_return: float, length: int) -> None:
        self.last_return = episode_return
        self.scalar("charts/episodic_return", episode_return, step)
        self.scalar("charts/episodic_length", length, step)

    def progress(self, step: int, epsilon: float, force: bool = False) -> None:
        """Steps per second are measured since the previous line, so they show the current phase."""
        now = time.time()
        if not force and now - self.last_print < self.every_s:
            return
        sps = int((step - self.last_step) / max(now - self.last_print, 1e-9))
        self.last_print, self.last_step = now, step
        eta = (self.total_steps - step) / max(sps, 1)
        ret = "-" if self.last_return is None else f"{self.last_return:.1f}"
        ev = "-" if self.last_eval is None else f"{self.last_eval:.1f}"
        line = (f"step {step:>{len(str(self.total_steps))}}/{self.total_steps} | {sps} sps | eps {epsilon:.3f} | "
                f"return {ret} | eval {ev} | eta {time.strftime('%H:%M:%S', time.gmtime(eta))}")
        self.scalar("charts/SPS", sps, step)
        print(("\r" + line) if self.tty else line, end="" if self.tty else "\n", flush=True)

    def message(self, text: str) -> None:
        print(("\n" if self.tty else "") + text, flush=True)

    def close(self) -> None:
        if self.tty:
            print()
        self.writer.close()
