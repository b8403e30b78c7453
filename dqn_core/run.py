"""What every training file does around its loop.

- ``parse_args(Args)``: tyro parses the command line into the ``Args`` dataclass, then
  ``check_args`` rejects impossible settings before any env or network is built. With
  ``--resume PATH``, every flag not given defaults to the value saved in that checkpoint (and the
  run folder defaults to the one the checkpoint sits in). From then on the errors of
  ``dqn_core.errors`` print one line, ``error: ...``, and exit with code 2 (bad input) or 3
  (training diverged) instead of a traceback.
- ``within(kind, low, high=None, above=False)``: the annotation of a numeric flag, its valid range
  beside it in the file's ``Args`` (``gamma: within(float, 0, 1) = 0.99``), shown by ``--help``. A
  numeric flag without one is refused in one line naming the file and the flag. ``check_args``
  checks each numeric field ``args`` has against its range, then the settings that only fail
  together (batch size larger than the buffer, ...), ``--device``, the folder names, and the flags
  of each family the training file loaded (``Family.check_args``).
- ``pick_device(name, bf16=False)``: ``auto`` takes CUDA, then MPS, then the CPU; an unavailable
  device, a CUDA index that does not exist, or ``--bf16`` where bfloat16 autocast is not supported
  (MPS, CUDA before Ampere) is one ``UsageError`` line.
- ``bf16_autocast(device, enabled)``: ``torch.autocast`` to bfloat16 when enabled, else a no-op.
- ``fused_adam(device)``: whether ``torch.optim.Adam(fused=True)`` runs on that device (CPU, CUDA).
- ``clip_grad_norm(parameters, max_norm)``: the gradients of ``torch.nn.utils.clip_grad_norm_``, bit for
  bit, without its multiplication by exactly 1.0 when the norm is already small enough; ``max_norm`` 0
  does nothing.
- ``seed_everything(seed, deterministic)``: python, numpy and torch; ``deterministic`` makes CUDA
  use deterministic cuDNN kernels (CPU runs are deterministic for a fixed seed without it).
- ``make_run_dir(args, default_name)``: ``<output_dir>/<run_name>/`` with ``config.json`` (the
  args) inside; the default run name is ``<env>__<exp>__<seed>__<unix time>``. One process at a time
  holds a run folder: ``claim_run_dir`` takes it atomically (a lock on ``<run>/run.lock``) before
  anything is written, and the lock ends with the process, however it ends.
- ``RunLogger``: TensorBoard scalars under ``<run>/tb`` and a compact progress line (step, SPS,
  epsilon, last episode return, last eval, ETA) refreshed at most a few times a second;
  ``read_scalars(tb)`` reads every point of them back, per tag, in step order.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import fcntl
import json
import math
import os
import random
import sys
import time
import typing
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import numpy as np
import torch
import tyro

from dqn_core import envs
from dqn_core.checkpoint import load_checkpoint
from dqn_core.errors import CheckpointError, TrainingDiverged, UsageError

T = TypeVar("T")


_EXIT_CODES = {UsageError: 2, CheckpointError: 2, TrainingDiverged: 3}


def _one_line_errors(kind, value, traceback) -> None:
    for error, code in _EXIT_CODES.items():
        if issubclass(kind, error):
            sys.stdout.flush()
            print(("\n" if sys.stdout.isatty() else "") + f"error: {value}", file=sys.stderr, flush=True)
            release_all_run_dirs()  # os._exit skips atexit
            os._exit(code)  # after an uncaught exception, only _exit can choose the exit code
    sys.__excepthook__(kind, value, traceback)


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _number(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


@dataclasses.dataclass(frozen=True)
class Range:
    """A closed interval by default; ``above`` makes the low end open (``> low``)."""

    low: float
    high: float | None = None
    above: bool = False

    @property
    def text(self) -> str:
        if self.high is None:
            return f"{'>' if self.above else '>='} {_number(self.low)}"
        return f"in {'(' if self.above else '['}{_number(self.low)}, {_number(self.high)}]"

    def __contains__(self, value: float) -> bool:
        if isinstance(value, float) and not math.isfinite(value):
            return False
        low_ok = value > self.low if self.above else value >= self.low
        return low_ok and (self.high is None or value <= self.high)


def within(kind: type, low: float, high: float | None = None, above: bool = False) -> Any:
    """The annotation of a numeric flag with its valid range, ``Annotated[kind, Range(...)]``: ``check_args``
    refuses values outside it and ``--help`` shows it after the field's docstring, e.g. ``(in [0, 1], default:
    0.99)``. Write ``gamma: within(float, 0, 1) = 0.99`` in a file's ``Args``."""
    valid = Range(low, high, above)
    shown = tyro.conf.arg(help_behavior_hint=lambda default: f"({valid.text}, default: {default})")
    return Annotated[kind, valid, shown]


DEVICES = "auto, cpu, cuda, cuda:N or mps"


def numeric_fields(cls: type) -> dict[str, Range | None]:
    """The int and float fields of a dataclass (bools are not numbers here), each with its ``within`` range or None."""
    hints = typing.get_type_hints(cls, include_extras=True)
    fields = {}
    for field in dataclasses.fields(cls):
        hint = hints[field.name]
        kind, extras = (typing.get_args(hint)[0], hint.__metadata__) if hasattr(hint, "__metadata__") else (hint, ())
        if kind in (int, float):
            fields[field.name] = next((x for x in extras if isinstance(x, Range)), None)
    return fields


def _source(cls: type) -> str:
    """The file that defines ``cls``, relative to the working directory when it is below it."""
    path = Path(getattr(sys.modules.get(cls.__module__), "__file__", None) or cls.__module__).resolve()
    return str(path.relative_to(Path.cwd())) if path.is_relative_to(Path.cwd()) else str(path)


def check_args(args: Any) -> None:
    """Raise UsageError for settings no run can use. Only checks the fields ``args`` has."""
    a = vars(args)

    def need(ok: bool, message: str) -> None:
        if not ok:
            raise UsageError(message)

    for name, valid in numeric_fields(type(args)).items():
        if valid is None:
            raise UsageError(f"{_source(type(args))}: {flag(name)} has no stated range; annotate it in Args as "
                             f"{name}: within(int or float, low, high) = ...")
        need(a[name] in valid, f"{flag(name)} must be {valid.text}, got {a[name]}")
    if "batch_size" in a and "buffer_size" in a:
        need(a["batch_size"] <= a["buffer_size"], f"--batch-size {a['batch_size']} is larger than "
             f"--buffer-size {a['buffer_size']}; lower one or raise the other")
    if "hidden" in a:
        need(len(a["hidden"]) >= 1 and all(1 <= h <= 4096 for h in a["hidden"]),
             f"--hidden needs one or more layer sizes, each in [1, 4096], got {' '.join(map(str, a['hidden']))}")
    if "v_min" in a and "v_max" in a:
        need(a["v_min"] < a["v_max"], f"--v-min {a['v_min']} must be below --v-max {a['v_max']}")
    if "n_step" in a and "buffer_size" in a:
        need(a["n_step"] <= a["buffer_size"], f"--n-step {a['n_step']} is larger than --buffer-size {a['buffer_size']}")
    if "learning_starts" in a and "batch_size" in a:
        need(a["learning_starts"] >= a["batch_size"], f"--learning-starts {a['learning_starts']} is smaller than "
             f"--batch-size {a['batch_size']}: the first update needs a full batch in the buffer")
    if "learning_starts" in a and "total_timesteps" in a:
        need(a["learning_starts"] < a["total_timesteps"],
             f"--learning-starts {a['learning_starts']} leaves no training in --total-timesteps {a['total_timesteps']}")
    for name in ("run_name", "exp_name"):
        value = a.get(name)
        if value is not None:
            need(value not in ("", ".", "..") and "/" not in value and os.sep not in value,
                 f"{flag(name)} must be a folder name without path separators, got {value!r}; "
                 "use --output-dir for the parent folder")
    if a.get("swanlab"):
        raise UsageError("SwanLab logging is not built in; logs go to TensorBoard (<run>/tb); drop --swanlab")
    if a.get("optimize_memory_usage") is False:
        raise UsageError("the frame buffer always stores each frame once; --no-optimize-memory-usage is not offered")
    if "device" in a:
        name = a["device"]
        index = name.removeprefix("cuda:")
        need(name in ("auto", "cpu", "cuda", "mps") or (name.startswith("cuda:") and index.isdigit()),
             f"--device must be {DEVICES}, got {name!r}")
    for family in envs.loaded():  # the training file's own family checks the flags it adds
        if family.check_args is not None:
            family.check_args(a)


def _resume_defaults(cls: type[T], argv: list[str]) -> T | None:
    """With --resume PATH on the command line, the checkpoint's saved args become the defaults."""
    path = next((argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--resume"), None)
    path = next((a.split("=", 1)[1] for a in argv if a.startswith("--resume=")), path)
    if path is None:
        return None
    saved = load_checkpoint(path)  # memory-mapped: reading the args does not load a saved buffer
    if "args" not in saved or "format" in saved and "parts" not in saved:  # model files keep args, not parts
        raise CheckpointError(f"{path} is a model file, not a training checkpoint; resume from <run>/checkpoints/")
    names = {f.name for f in dataclasses.fields(cls)}
    defaults = {k: v for k, v in saved["args"].items() if k in names}
    checkpoint = Path(path).resolve()
    if checkpoint.parent.name == "checkpoints":  # continue in the folder the run is in now, even if it moved
        defaults["output_dir"], defaults["run_name"] = str(checkpoint.parents[2]), checkpoint.parents[1].name
    return cls(**defaults)


def install_one_line_errors() -> None:
    """Our errors (``UsageError``, ...) print as one ``error:`` line with their exit code, not a traceback."""
    sys.excepthook = _one_line_errors


def parse_args(cls: type[T]) -> T:
    install_one_line_errors()
    # Adam's state decays into denormal floats, ~14x slower on x86 CPUs (experiments/README.md, E1): flush them to
    # zero, first thing, before torch starts the worker threads a later setting would not reach
    torch.set_flush_denormal(True)
    args = tyro.cli(cls, default=_resume_defaults(cls, sys.argv[1:]))
    check_args(args)
    return args


def pick_device(name: str, bf16: bool = False) -> torch.device:
    mps = getattr(torch.backends, "mps", None)
    mps_ok = mps is not None and mps.is_available()
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "mps" if mps_ok else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise UsageError(f"--device {name} was asked for but CUDA is not available; use --device cpu or auto")
        index = int(name.split(":", 1)[1]) if ":" in name else 0
        if index >= torch.cuda.device_count():
            raise UsageError(f"--device {name}: this machine has {torch.cuda.device_count()} CUDA device(s), "
                             f"cuda:0 to cuda:{torch.cuda.device_count() - 1}")
        device = torch.device("cuda", index)
        if bf16 and not torch.cuda.is_bf16_supported():
            raise UsageError(f"--bf16: {torch.cuda.get_device_name(index)} has no bfloat16 support; drop --bf16")
        return device
    if name == "mps":
        if not mps_ok:
            raise UsageError("--device mps was asked for but MPS is not available; use --device cpu or auto")
        if bf16:
            raise UsageError("--bf16 is not supported on mps; drop --bf16")
    return torch.device(name)


def bf16_autocast(device: torch.device, enabled: bool) -> contextlib.AbstractContextManager:
    """bfloat16 autocast on ``device`` when ``enabled`` (``pick_device`` has checked it is supported)."""
    return torch.autocast(device.type, dtype=torch.bfloat16) if enabled else contextlib.nullcontext()


def fused_adam(device: torch.device) -> bool:
    """Adam's fused kernel (one kernel for all parameters, ~7x faster on this CPU) exists for CPU and CUDA."""
    return device.type in ("cpu", "cuda")


def clip_grad_norm(parameters: Iterable[torch.nn.Parameter], max_norm: float) -> torch.Tensor | None:
    """Scales the gradients to a global L2 norm of at most ``max_norm``; returns the norm before. ``max_norm`` 0
    leaves them as they are and returns None, without measuring the norm.

    The same numbers as ``torch.nn.utils.clip_grad_norm_``, which multiplies every gradient by
    ``min(1, max_norm / (norm + 1e-6))`` even when that factor is exactly 1. On the CPU the product is
    skipped then (docs/measurements.md, "Next to CleanRL and SB3", says what that saves). On a GPU the test
    would make the host wait for the norm, so there it always multiplies, as torch does."""
    if max_norm <= 0:
        return None
    params = [p for p in parameters if p.grad is not None]
    norm = torch.nn.utils.get_total_norm([p.grad for p in params])
    if norm.device.type != "cpu" or max_norm / (norm + 1e-6) < 1.0:  # torch's own clip factor, below 1
        torch.nn.utils.clip_grads_with_norm_(params, max_norm, norm)
    return norm


def seed_everything(seed: int, deterministic: bool) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.backends.cudnn.deterministic = deterministic
    if deterministic:
        torch.backends.cudnn.benchmark = False


LOCK_NAME = "run.lock"
_claims: dict[Path, int] = {}  # the run folders this process holds -> their open lock files


def claim_run_dir(run_dir: Path) -> None:
    """Makes ``run_dir`` (parents included) and claims it for this process until ``release_run_dir`` or its end;
    one ``UsageError`` line if any claim already holds it, in this process or another.

    The claim is an exclusive ``flock`` on ``<run_dir>/run.lock``, a file that holds the claimer's pid: taking it is
    atomic, so of two processes that start at once exactly one gets the folder. The kernel drops the lock when its
    process ends, however it ends (kill -9 included): a run.lock left by a killed run never blocks; the next claim
    takes it over. A release (and the end of the process) deletes the file."""
    run_dir = Path(run_dir)
    lock = run_dir / LOCK_NAME
    while True:
        run_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = os.read(fd, 32).decode(errors="replace").strip()
            os.close(fd)
            raise UsageError(f"{run_dir} is in use by {f'process {pid}' if pid else 'another process'} (its "
                             f"{LOCK_NAME}); choose another --run-name, or wait for that run to end") from None
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the file was released (deleted) after we opened it: claim a fresh one
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    _claims[run_dir.resolve()] = fd


def release_run_dir(run_dir: Path) -> None:
    """Ends this process's claim on ``run_dir`` (if it holds one) and deletes its run.lock."""
    run_dir = Path(run_dir).resolve()
    fd = _claims.pop(run_dir, None)
    if fd is not None:
        (run_dir / LOCK_NAME).unlink(missing_ok=True)  # deleted while still locked: see claim_run_dir's loop
        os.close(fd)


def release_all_run_dirs() -> None:
    for run_dir in list(_claims):
        release_run_dir(run_dir)


atexit.register(release_all_run_dirs)  # normal exit, an uncaught exception, Ctrl-C


def make_run_dir(args: Any, default_name: str, check: Callable[[Path], None] | None = None) -> Path:
    """Claims the run folder (``claim_run_dir``), then ``check(run_dir)`` may refuse it (the claim is released),
    then writes config.json; fills in ``args.run_name`` if it was unset."""
    args.run_name = args.run_name or default_name
    run_dir = Path(args.output_dir) / args.run_name
    try:
        claim_run_dir(run_dir)
        try:
            if check is not None:
                check(run_dir)
            (run_dir / "config.json").write_text(json.dumps(dataclasses.asdict(args), indent=2) + "\n")
        except BaseException:
            release_run_dir(run_dir)
            raise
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

    def progress(self, step: int, epsilon: float, force: bool = False, extra: str = "") -> None:
        """Steps per second are measured since the previous line, so they show the current phase; ``extra``
        (the monitors' summaries) ends the line."""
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
        line += f" | {extra}" if extra else ""
        self.scalar("charts/SPS", sps, step)
        print(("\r" + line) if self.tty else line, end="" if self.tty else "\n", flush=True)

    def message(self, text: str) -> None:
        print(("\n" if self.tty else "") + text, flush=True)

    def close(self) -> None:
        if self.tty:
            print()
        self.writer.close()


def read_scalars(tb: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar a run logged under ``tb`` (its ``<run>/tb``): tag -> [(step, value)] in step order."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tb), size_guidance={"scalars": 0})  # 0: keep every point, not a sample
    events.Reload()
    return {tag: sorted((e.step, e.value) for e in events.Scalars(tag)) for tag in events.Tags()["scalars"]}
