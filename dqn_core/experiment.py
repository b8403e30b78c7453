"""Everything a long run needs around the DQN loop, called from each training file in a few lines.

    checkpoint_parts = {"q_network": q_network, "target_network": target_network, "optimizer": optimizer,
                        "rng": rng, "env": env, "buffer": rb}   # what a checkpoint holds, named in the file
    experiment = Experiment(args, ALGO, checkpoint_parts, eval_env, device)
    experiment.monitor("dead_units")                       # instruments read during the run (dqn_core.monitors)
    start_step, obs, learning_starts = experiment.begin()  # --resume's step (or 0), the first obs, learning's start
    for global_step in range(start_step, args.total_timesteps):
        ...                                                # act, step, store, train, sync target
        experiment.log_episode(global_step, info)          # full-game returns from info["episode"]
        experiment.log_train(loss, q_sa, grad_norm)        # after each update (no GPU sync here)
        experiment.after_step(global_step + 1, obs, epsilon)  # losses, divergence check, eval, checkpoints
    experiment.finish()                                    # final eval, final model

**The parts.** ``checkpoint_parts`` maps names to the objects whose state a checkpoint holds. A part is an
object with ``state_dict()`` / ``load_state_dict()`` (networks, optimizers, buffers, anything a
variant adds: a schedule, a priority tree), a ``numpy.random.Generator``, or a gymnasium env
(``dqn_core.env_state``). Three names have a role: ``"q_network"`` is the network evaluated and
saved as the model; ``"buffer"`` is written only with ``--save-buffer``; ``"env"`` is restored only
together with the buffer, when its family can be captured at all (Atari, classic control): a
resume without a saved buffer starts a new episode (the frame buffer needs episode starts), and
``experiment.env_restored`` tells the loop which; ``begin()`` hands the loop that episode's observation,
and a resume without a buffer learns only once ``min(learning_starts, buffer_size)`` new
transitions are in. A restored buffer whose env could not be restored gets
``end_episode()``. An optimizer gets back its state (moments, step counts) but keeps the settings it
was built with, so that ``--resume <file> --learning-rate <x>`` trains on with ``x``. Besides its
parts, a checkpoint holds the step, the args, the network config, the global random states (python,
numpy, torch on the CPU and on the training device only), and the run's bookkeeping (episode count,
eval history, best eval mean, the loop's current obs).

Guarantees:

- Evaluation every ``eval_freq`` steps plays ``eval_episodes`` full games on ``eval_env`` (its own
  seed, the same games each time), greedy unless ``eval_epsilon`` > 0. Each result is appended to
  ``<run>/eval.csv`` (step, mean_return, std_return, mean_length, episodes), to TensorBoard, and
  printed as a table row. When the mean improves, ``<run>/best_model/best_model.pt`` is rewritten.
- Episode extras (numbers an env adds to ``info["episode"]``, see ``dqn_core.envs.common.EpisodeStats``):
  each training episode's go to TensorBoard as ``episode/<key>`` and into running sums
  (``training_extras()`` averages them over every training episode, across resumes); each
  evaluation's means go to TensorBoard as ``eval/<key>`` and to ``<run>/eval_extras.csv``, with
  what the optional ``summarize(means)`` computes from them (the Crafter score). After each
  evaluation the optional ``after_eval(step, run_dir)`` runs (Pokemon Red draws its exploration maps).
- Every ``checkpoint_freq`` steps ``<run>/checkpoints/<algo>_<step>_steps.pt`` is written
  atomically. Every 100 steps the latest TD loss and mean Q are logged and checked: a non-finite
  one writes ``<algo>_<step>_steps_nonfinite.pt`` (the same step convention) and stops the run. With
  them goes ``losses/grad_norm_max``, the largest gradient norm before clipping of the updates since (where the
  file clips).
- Monitors (``experiment.monitor("dead_units", ...)``, see ``dqn_core.monitors``) are read every
  ``MONITOR_EVERY`` steps once this process has made an update, and at the last step: each value goes to
  TensorBoard, each summary into the progress line. A non-finite value is logged as read and said in
  one line per monitor (again only after it was finite); it never stops the run. A run without an
  update says once, at the end, that nothing was measured. Their state (``dead since``) is in checkpoints.
- ``resume`` continues exactly where the checkpoint was taken when it holds the buffer (a test
  checks bit-for-bit equality with an uninterrupted run). The run folder: resuming the run's latest
  checkpoint continues in that run's folder (eval rows a killed run wrote after it are redone);
  resuming an earlier one, whose run already holds later checkpoints or a later final model, is
  refused in one line unless ``--run-name`` names a new folder. A fresh run never writes into a
  folder that already holds a run. A run folder is claimed by one process at a time (``make_run_dir``),
  from before its first file until ``finish()`` or the process's end: a second one is refused in one line.
- Model files (``best_model.pt``, ``final_model.pt``) hold ``{"format", "q_network", "network",
  "env_id", "algo", "step", "args"}``; ``load_model`` rebuilds the network from them (or from a checkpoint),
  and ``env_for_model`` builds the env it plays, checked against the network's input and actions.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import random
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from dqn_core.checkpoint import default_codec, load_checkpoint, save_checkpoint
from dqn_core.env_state import env_state, restorable, restore_env_state, state_fits
from dqn_core.errors import CheckpointError, TrainingDiverged, UsageError
from dqn_core.evaluation import evaluate
from dqn_core.monitors import Monitor, build
from dqn_core.networks import build_q_network, describe, reads_pixels
from dqn_core.run import RunLogger, make_run_dir, release_run_dir

FORMAT = 2  # version of the checkpoint layout; 1 was the layout before the parts were named
EVAL_COLUMNS = ("step", "mean_return", "std_return", "mean_length", "episodes")
CHECK_EVERY = 100  # steps between loss logs and divergence checks
MONITOR_EVERY = 1000  # steps between monitor readings (a multiple of CHECK_EVERY: after the divergence check)


def _numpy(value: Any) -> Any:
    """Tensors (as checkpoints store arrays) back to numpy, inside nested containers."""
    if isinstance(value, torch.Tensor):
        return value.numpy()
    if isinstance(value, dict):
        return {k: _numpy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_numpy(v) for v in value]
    if isinstance(value, tuple):
        return tuple(_numpy(v) for v in value)
    return value


def _check_format(saved: dict[str, Any], path: str | Path) -> None:
    if saved.get("format") != FORMAT:
        raise CheckpointError(f"{path} was written by an older version of dqn (checkpoint format "
                              f"{saved.get('format', 1)}, this version reads {FORMAT}); use the version that wrote it")


def check_compatible(saved: dict[str, Any], path: str | Path, algo: str, env_id: str, network: dict) -> None:
    """UsageError unless a checkpoint fits this script, env and network."""
    if saved.get("algo") != algo:
        raise UsageError(f"{path} was written by {saved.get('algo')}; load it with algos/{saved.get('algo')}.py")
    if saved.get("network") != network:
        raise UsageError(f"{path} holds {describe(saved['network'])}, but {env_id} needs {describe(network)}")


def load_model(path: str | Path, device: torch.device | str = "cpu") -> tuple[torch.nn.Module, dict[str, Any]]:
    """A Q-network (in eval mode, on ``device``) and its metadata from a model file or a checkpoint."""
    saved = load_checkpoint(path)
    weights = saved.get("q_network", saved.get("parts", {}).get("q_network"))
    if weights is None or "network" not in saved:
        raise CheckpointError(f"{path} is not a dqn model or checkpoint (no q_network inside)")
    _check_format(saved, path)
    q_network = build_q_network(saved["network"], device)
    q_network.load_state_dict(weights)
    return q_network.eval(), saved


def env_for_model(path: str | Path, saved: dict[str, Any], env_id: str | None = None, seed: int | None = None,
                  render_mode: str | None = None) -> gym.Env:
    """The env a model file plays: its own env id (or ``env_id``), built by the family that owns it (or, for an id
    no family owns, the one that plays pixel or vector models: ``dqn_core.envs.family_for``)."""
    from dqn_core.envs import family_for

    network = saved["network"]
    env_id = env_id or saved["env_id"]
    pixels = reads_pixels(network)
    trained = dict(saved.get("args", {}))  # the settings the model was trained with (older model files have none)
    trained.setdefault("frame_stack", network.get("in_channels"))
    try:
        env = family_for(env_id, pixels).model_env(env_id, trained, network, seed, render_mode)
    except UsageError as err:
        raise UsageError(f"{path} holds {describe(network)} and cannot play {env_id}: {err}") from None
    n_actions, obs_shape = int(env.action_space.n), tuple(env.observation_space.shape)
    if network["kind"] == "recurrent":
        expected = tuple(network["obs_shape"])
    elif "in_channels" in network:  # a CNN over (C, H, W)
        if len(obs_shape) == 4:  # stacked multi-channel frames (k, C, H, W): the network reads k * C channels
            obs_shape = (obs_shape[0] * obs_shape[1], *obs_shape[2:])
        expected = (network["in_channels"], *network.get("frame_size", (84, 84)))
    else:  # the MLP flattens what it is given: a stack of k vectors (k, n) is k * n numbers
        obs_shape, expected = (math.prod(obs_shape),), (network["obs_dim"],)
    if network["n_actions"] != n_actions or obs_shape != expected:
        raise UsageError(f"{path} was trained for {network['n_actions']} actions and observations "
                         f"{expected}; {env_id} has {n_actions} and {obs_shape}")
    return env


def _state_of(part: Any) -> Any:
    if isinstance(part, np.random.Generator):
        return part.bit_generator.state
    if isinstance(part, gym.Env):
        return env_state(part) if restorable(part) else None
    return part.state_dict()


def _restore(part: Any, state: Any) -> None:
    if isinstance(part, np.random.Generator):
        part.bit_generator.state = _numpy(state)
    elif isinstance(part, gym.Env):
        restore_env_state(part, _numpy(state))
    elif isinstance(part, torch.optim.Optimizer):
        # the moments and step counts come back; the settings (lr, eps, betas, ...) stay those this run built from
        # its flags: the checkpoint's, unless the command line changed one (load_state_dict would undo that)
        settings = [{k: v for k, v in group.items() if k != "params"} for group in part.param_groups]
        part.load_state_dict(state)
        for group, kept in zip(part.param_groups, settings, strict=True):
            group.update(kept)
    else:
        part.load_state_dict(state)


def _checkpoint_step(path: Path) -> int | None:
    match = re.fullmatch(r".*_(\d+)_steps", path.stem)
    return int(match.group(1)) if match else None


def _later_state(run_dir: Path, step: int) -> list[str]:
    """Files of ``run_dir`` that hold training after ``step``: checkpoints and the final model."""
    later = sorted(p.name for p in (run_dir / "checkpoints").glob("*_steps.pt") if (_checkpoint_step(p) or 0) > step)
    final = run_dir / "final_model.pt"
    if final.is_file():
        try:
            final_step = int(load_checkpoint(final).get("step", math.inf))
        except CheckpointError:
            final_step = math.inf
        if final_step > step:
            later.append("final_model.pt")
    return later


def _holds_a_run(folder: Path) -> bool:
    return any((folder / name).exists() for name in ("eval.csv", "checkpoints", "final_model.pt"))


def _refuse_a_run(folder: Path) -> None:
    if _holds_a_run(folder):
        raise UsageError(f"{folder} already holds a run; choose another --run-name, or continue it with --resume "
                         "<its latest checkpoint>")


def _global_rng(device: torch.device) -> dict[str, Any]:
    rng: dict[str, Any] = {"python": list(random.getstate()), "numpy": np.random.get_state(legacy=False),
                           "torch": torch.get_rng_state(), "device": device.type}
    if device.type == "cuda":
        rng["device_state"] = torch.cuda.get_rng_state(device)
    elif device.type == "mps":
        rng["device_state"] = torch.mps.get_rng_state()
    return rng


def _set_global_rng(saved: dict[str, Any], device: torch.device) -> None:
    rng = _numpy({k: v for k, v in saved.items() if k not in ("torch", "device_state")})
    random.setstate((rng["python"][0], tuple(rng["python"][1]), rng["python"][2]))
    np.random.set_state(rng["numpy"])
    torch.set_rng_state(saved["torch"])
    if "device_state" in saved and saved["device"] == device.type:  # a CUDA run resumed on the CPU skips it
        if device.type == "cuda":
            torch.cuda.set_rng_state(saved["device_state"], device)
        elif device.type == "mps":
            torch.mps.set_rng_state(saved["device_state"])


class Experiment:
    def __init__(self, args: Any, algo: str, parts: dict[str, Any], eval_env: gym.Env, device: torch.device,
                 summarize: Callable[[dict[str, float]], dict[str, float]] | None = None,
                 after_eval: Callable[[int, Path], None] | None = None):
        missing = {"q_network", "buffer", "env"} - set(parts)
        if missing:
            raise TypeError(f"Experiment needs the parts {sorted(missing)} too")
        self.args, self.algo, self.parts, self.eval_env, self.device = args, algo, parts, eval_env, device
        self.summarize = summarize
        self.after_eval = after_eval
        self.extras_total: dict[str, float] = {}  # sums of the episode extras over all training episodes
        self.extras_episodes = 0
        self.extras_history: list[dict[str, float]] = []  # one row per evaluation that had extras
        self.q_network: torch.nn.Module = parts["q_network"]
        self.resumed = self.buffer_restored = self.env_restored = False
        self.episodes = 0
        self.eval_history: list[dict[str, float]] = []
        self.best_mean = -math.inf
        self.obs: Any = None
        self.epsilon = 1.0
        self.steps_done = 0
        self.started: tuple[int, float] = (0, time.time())  # (step, time) when this process began its loop
        self.learning_since: tuple[int, float] | None = None  # ... and when it first trained
        self._train_stats: tuple[torch.Tensor, torch.Tensor] | None = None  # the latest (loss, q_sa)
        self._grad_norm_max: torch.Tensor | None = None  # the largest pre-clip gradient norm since the last log
        self.monitors: list[Monitor] = []
        self._monitor_states: dict[str, Any] = {}  # from the checkpoint resumed, for monitors added later
        self._monitored_at: int | None = None  # the step of the latest reading
        self._nonfinite: set[str] = set()  # tags whose latest reading was not finite
        self._monitor_line = ""
        self.learning_starts: int | None = None  # as begin() tells the loop
        self.log: RunLogger
        self.run_dir: Path

    # -- start / resume -------------------------------------------------------------------------
    def _make_run_dir(self, check: Callable[[Path], None]) -> None:
        """Claims the run folder for this process, then ``check`` refuses it or not (see ``make_run_dir``)."""
        a = self.args
        self.run_dir = make_run_dir(a, f"{a.env_id.replace('/', '-')}__{a.exp_name}__{a.seed}__{int(time.time())}",
                                    check)

    def start(self) -> int:
        """Makes the run folder and returns the first step: 0, or the step of ``--resume``."""
        if self.args.resume:
            return self._resume(self.args.resume)
        self._make_run_dir(_refuse_a_run)
        self.log = RunLogger(self.run_dir, self.args.total_timesteps)
        self.started = (0, time.time())
        return 0

    def begin(self) -> tuple[int, Any, int]:
        """``start``, then what the loop needs to begin: the first step (0, or the step of ``--resume``), the first
        observation (the episode in progress when the env was restored with the buffer, else a new episode seeded
        with ``args.seed + step``) and the step learning starts at (a resumed run whose checkpoint held no buffer
        first refills ``min(learning_starts, buffer_size)`` transitions)."""
        step = self.start()
        obs = self.obs if self.env_restored else self.parts["env"].reset(seed=self.args.seed + step)[0]
        learning_starts = self.args.learning_starts
        if self.resumed and not self.buffer_restored:
            learning_starts = step + min(self.args.learning_starts, self.args.buffer_size)
        self.learning_starts = learning_starts
        return step, obs, learning_starts

    def _check_run_folder(self, path: str, step: int) -> None:
        """The resumed run must not overwrite what its run folder holds after ``step`` (see the docstring)."""
        target = (Path(self.args.output_dir) / self.args.run_name).resolve()
        checkpoint = Path(path).resolve()
        own = checkpoint.parents[1] if checkpoint.parent.name == "checkpoints" else None
        if not target.exists():
            return
        if target == own:
            later = _later_state(target, step)
            if later:
                raise UsageError(f"{path} is at step {step}, but its run folder already holds later training "
                                 f"({', '.join(later)}); pass --run-name <new folder> to branch off from it")
        elif _holds_a_run(target):
            raise UsageError(f"{target} already holds another run; choose another --run-name")

    def _resume(self, path: str) -> int:
        saved = load_checkpoint(path)
        _check_format(saved, path)
        check_compatible(saved, path, self.algo, self.args.env_id, self.q_network.config)
        if saved.get("nonfinite"):
            raise UsageError(f"{path} was saved after the loss became non-finite; resume an earlier checkpoint")
        if set(saved["parts"]) != set(self.parts):
            raise CheckpointError(f"{path} holds the parts {sorted(saved['parts'])}, but algos/{self.algo}.py "
                                  f"saves {sorted(self.parts)}; resume it with the version that wrote it")
        step = int(saved["step"])
        if self.args.total_timesteps < step:
            raise UsageError(f"--total-timesteps {self.args.total_timesteps} is below the checkpoint's step {step}")
        parts = saved["parts"]
        env = self.parts["env"]
        self.buffer_restored = parts["buffer"] is not None
        self.env_restored = self.buffer_restored and parts["env"] is not None and restorable(env)
        if self.env_restored and not state_fits(env, _numpy(parts["env"])):
            raise CheckpointError(f"{path} holds the env state of differently built wrappers (an older dqn version?); "
                                  "resume it with the version that wrote it")
        for name, part in self.parts.items():
            if isinstance(part, torch.optim.Optimizer):
                saved_groups = [len(g["params"]) for g in parts[name]["param_groups"]]
                groups = [len(g["params"]) for g in part.param_groups]
                if saved_groups != groups:
                    raise CheckpointError(f"{path} holds an optimizer with parameter groups of {saved_groups} "
                                          f"tensors, this run's has {groups} (an older dqn version?); resume it with "
                                          "the version that wrote it")
        self._check_run_folder(path, step)
        for name, part in self.parts.items():
            if name == "env" and not self.env_restored or name == "buffer" and not self.buffer_restored:
                continue
            try:
                _restore(part, parts[name])
            except CheckpointError as err:  # a compressed buffer chunk that is corrupt or cut short
                raise CheckpointError(f"checkpoint {path} is unreadable: its {name} part: {err}") from None
        # only now: a checkpoint that does not fit must not touch any run folder; checked again once claimed, since
        # another process may have trained in that folder meanwhile
        self._make_run_dir(lambda _: self._check_run_folder(path, step))
        _set_global_rng(saved["rng"], self.device)
        run = saved["run"]
        self.episodes = int(run["episodes"])
        self.eval_history = [dict(row) for row in run["eval_history"]]
        self.best_mean = float(run["best_mean"])
        self.obs = _numpy(run["obs"])
        self.extras_total = dict(run.get("extras_total", {}))
        self.extras_episodes = int(run.get("extras_episodes", 0))
        self.extras_history = [dict(row) for row in run.get("extras_history", [])]
        self._monitor_states = dict(run.get("monitors", {}))
        for monitor in self.monitors:
            if monitor.name in self._monitor_states:
                monitor.load_state_dict(self._monitor_states[monitor.name])  # type: ignore[attr-defined]
        self._rewrite_eval_csv()
        self.log = RunLogger(self.run_dir, self.args.total_timesteps, start_step=step, purge_step=step)
        buffer = self.parts["buffer"]
        if self.buffer_restored and not self.env_restored:
            buffer.end_episode()  # the env starts a new episode: the stored one ends where it was cut
        if self.env_restored:
            what = f"replay buffer restored ({len(buffer):,} transitions), env restored mid-episode"
        elif self.buffer_restored:
            what = f"replay buffer restored ({len(buffer):,} transitions); this env cannot be restored, a new " \
                   "episode starts"
        else:
            what = "the checkpoint holds no replay buffer (saved without --save-buffer): a new episode starts " \
                   "and training waits while the buffer refills"
        self.log.message(f"resumed from {path} at step {step}: {what}")
        self.resumed = True
        self.started, self.steps_done = (step, time.time()), step
        return step

    # -- during the loop ------------------------------------------------------------------------
    def monitor(self, *monitors: str | Monitor) -> None:
        """Reads these monitors during the run: names of ``dqn_core.monitors.build`` (made from the parts) or
        objects with ``name``, ``read(step)`` and ``summary()``."""
        for monitor in monitors:
            monitor = build(monitor, self.parts) if isinstance(monitor, str) else monitor
            if monitor.name in self._monitor_states:
                monitor.load_state_dict(self._monitor_states[monitor.name])  # type: ignore[attr-defined]
            self.monitors.append(monitor)

    def _read_monitors(self, step: int) -> None:
        self._monitored_at = step
        summaries, nonfinite = [], set()
        for monitor in self.monitors:
            values = monitor.read(step)
            bad = {tag: value for tag, value in values.items() if not math.isfinite(value)}
            for tag, value in values.items():
                self.log.scalar(tag, value, step)
            if set(bad) - self._nonfinite:
                self.log.message(f"step {step}: {', '.join(f'{t} = {v}' for t, v in bad.items())}: "
                                 f"{monitor.nonfinite_means}; logged as read, the run goes on")
            nonfinite |= set(bad)
            summaries.append(monitor.summary())
        self._nonfinite = nonfinite
        self._monitor_line = " | ".join(s for s in summaries if s)

    def log_episode(self, step: int, info: dict[str, Any]) -> None:
        if "episode" in info:
            self.episodes += 1
            self.log.episode(step, info["episode"]["r"], info["episode"]["l"])
            extras = {k: v for k, v in info["episode"].items() if k not in ("r", "l")}
            if extras:
                self.extras_episodes += 1
                for key, value in extras.items():
                    self.extras_total[key] = self.extras_total.get(key, 0.0) + value
                    self.log.scalar(f"episode/{key}", value, step)

    def training_extras(self) -> dict[str, float]:
        """Each episode extra averaged over every training episode so far (Crafter: the paper's success rates)."""
        return {k: v / self.extras_episodes for k, v in sorted(self.extras_total.items())} if self.extras_episodes \
            else {}

    def log_train(self, loss: torch.Tensor, q_sa: torch.Tensor, grad_norm: torch.Tensor | None = None) -> None:
        """Keeps the latest update's loss and Q(s, a), and the largest ``grad_norm`` (the gradient's norm before
        clipping, as ``dqn_core.run.clip_grad_norm`` returns it); ``after_step`` logs and checks them every 100
        steps."""
        if self.learning_since is None:
            self.learning_since = (self.steps_done, time.time())
        self._train_stats = (loss.detach(), q_sa.detach())
        if grad_norm is not None:
            grad_norm = grad_norm.detach()
            self._grad_norm_max = grad_norm if self._grad_norm_max is None else torch.maximum(self._grad_norm_max,
                                                                                             grad_norm)

    def _check_train_stats(self, step: int) -> None:
        if self._train_stats is None:
            return
        loss, q_sa = self._train_stats
        self._train_stats = None
        loss_value, q_value = loss.item(), q_sa.float().mean().item()
        if not (math.isfinite(loss_value) and math.isfinite(q_value)):
            path = self._checkpoint(step, nonfinite=True)
            fixes = "a lower --learning-rate, --loss huber"
            if "max_grad_norm" in vars(self.args):
                fixes += ", --max-grad-norm 10"
            raise TrainingDiverged(
                f"non-finite TD loss ({loss_value}) or mean Q ({q_value}) by step {step}; likely cause: a learning "
                f"rate too high or unclipped rewards (try {fixes}); state saved to {path}"
            )
        self.log.scalar("losses/td_loss", loss_value, step)
        self.log.scalar("losses/q_values", q_value, step)
        if self._grad_norm_max is not None:
            self.log.scalar("losses/grad_norm_max", self._grad_norm_max.item(), step)
            self._grad_norm_max = None

    def after_step(self, step: int, obs: Any, epsilon: float) -> None:
        """Called with the number of steps done and the loop's current obs (what a checkpoint saves)."""
        self.obs, self.epsilon, self.steps_done = obs, epsilon, step
        if step % CHECK_EVERY == 0:
            self._check_train_stats(step)
            self.log.scalar("charts/epsilon", epsilon, step)
            if self.monitors and step % MONITOR_EVERY == 0 and self.learning_since is not None:
                self._read_monitors(step)
        if self.args.eval_freq and step % self.args.eval_freq == 0:
            self.evaluate(step)
        if self.args.checkpoint_freq and step % self.args.checkpoint_freq == 0:
            self._checkpoint(step)
        self.log.progress(step, epsilon, extra=self._monitor_line)

    # -- evaluation, models, checkpoints --------------------------------------------------------
    def evaluate(self, step: int) -> None:
        result = evaluate(self.eval_env, self.q_network, self.args.eval_episodes, self.device,
                          epsilon=self.args.eval_epsilon, max_steps=self.args.eval_max_steps,
                          seed=self.args.seed + 10_000)
        row = {"step": step, "mean_return": result.mean, "std_return": result.std,
               "mean_length": result.mean_length, "episodes": len(result.returns)}
        self.eval_history.append(row)
        self._append_eval_csv(row)
        self.log.scalar("eval/mean_return", result.mean, step)
        self.log.scalar("eval/std_return", result.std, step)
        self.log.scalar("eval/mean_length", result.mean_length, step)
        extras = result.mean_extras
        if extras:
            if self.summarize is not None:
                extras = {**self.summarize(extras), **extras}
            row_extras = {"step": step, **extras}
            self.extras_history.append(row_extras)
            self._rewrite_extras_csv()
            for key, value in extras.items():
                self.log.scalar(f"eval/{key}", value, step)
        self.log.last_eval = result.mean
        if len(self.eval_history) == 1:
            self.log.message("| Training Steps | Mean Eval Return | Std Dev | Mean Episode Length |")
        self.log.message(f"| {step:>14} | {result.mean:>16.2f} | {result.std:>7.2f} | {result.mean_length:>19.1f} |")
        if result.mean > self.best_mean:
            self.best_mean = result.mean
            self._save_or_warn(self.run_dir / "best_model" / "best_model.pt", self._model_payload(step))
        if self.after_eval is not None:
            self.after_eval(step, self.run_dir)

    def _model_payload(self, step: int) -> dict[str, Any]:
        return {"format": FORMAT, "q_network": self.q_network.state_dict(), "network": self.q_network.config,
                "env_id": self.args.env_id, "algo": self.algo, "step": step, "args": dataclasses.asdict(self.args)}

    def _checkpoint(self, step: int, nonfinite: bool = False) -> Path:
        started = time.time()
        parts = {name: None if name == "buffer" and not self.args.save_buffer else _state_of(part)
                 for name, part in self.parts.items()}
        state = {
            "format": FORMAT, "algo": self.algo, "step": step, "args": dataclasses.asdict(self.args),
            "env_id": self.args.env_id, "network": self.q_network.config,
            "parts": parts,
            "rng": _global_rng(self.device),
            "run": {"episodes": self.episodes, "eval_history": self.eval_history, "best_mean": self.best_mean,
                    "obs": self.obs, "extras_total": self.extras_total, "extras_episodes": self.extras_episodes,
                    "extras_history": self.extras_history,
                    "monitors": {m.name: m.state_dict() for m in self.monitors if hasattr(m, "state_dict")}},
            "nonfinite": nonfinite,
        }
        suffix = "_nonfinite" if nonfinite else ""
        path = self.run_dir / "checkpoints" / f"{self.algo}_{step}_steps{suffix}.pt"
        self._save_or_warn(path, state)
        if self.args.save_buffer and path.is_file():  # the pause a buffer checkpoint costs the loop, for the log
            codec = default_codec()
            hint = "" if codec == "zstd" else ' (pip install -e ".[compress]" for zstd: faster, smaller)'
            self.log.message(f"checkpoint {path.name} with the replay buffer: {path.stat().st_size / 2**20:,.1f} MiB, "
                             f"{time.time() - started:.1f} s, {codec}{hint}")
        return path

    def _save_or_warn(self, path: Path, state: dict[str, Any]) -> None:
        try:
            save_checkpoint(path, state)
        except CheckpointError as err:  # keep training: the previous file is still whole
            self.log.message(f"warning: {err}")

    def _append_eval_csv(self, row: dict[str, float]) -> None:
        path = self.run_dir / "eval.csv"
        new = not path.exists()
        with path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=EVAL_COLUMNS)
            if new:
                writer.writeheader()
            writer.writerow(row)

    def _rewrite_eval_csv(self) -> None:
        (self.run_dir / "eval.csv").unlink(missing_ok=True)  # drop rows written after the checkpoint
        for row in self.eval_history:
            self._append_eval_csv(row)
        self._rewrite_extras_csv()

    def _rewrite_extras_csv(self) -> None:
        """``eval_extras.csv``: per evaluation, the mean of each episode extra (and what ``summarize`` adds)."""
        path = self.run_dir / "eval_extras.csv"
        path.unlink(missing_ok=True)
        if not self.extras_history:
            return
        columns = list(dict.fromkeys(k for row in self.extras_history for k in row))
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=columns, restval="")
            writer.writeheader()
            writer.writerows(self.extras_history)

    def _report_speed(self, step: int) -> None:
        now = time.time()
        line = f"trained {step - self.started[0]} steps in {now - self.started[1]:.1f} s"
        line += f" ({(step - self.started[0]) / max(now - self.started[1], 1e-9):.0f} sps"
        if self.learning_since is not None:
            first, since = self.learning_since
            line += f"; {(step - first) / max(now - since, 1e-9):.0f} sps while learning"
        self.log.message(line + ")")

    def finish(self) -> None:
        """Evaluate at the last step (unless that just happened) and save the final model."""
        step = self.args.total_timesteps
        if self.monitors and self.learning_since is not None and self._monitored_at != step:
            self._read_monitors(step)
        elif self.monitors and self.learning_since is None:
            self.log.message(f"monitors ({', '.join(m.name for m in self.monitors)}): nothing measured, this run "
                             f"made no update (it ended at step {step}, learning starts at step "
                             f"{self.learning_starts})")
        self.log.progress(step, self.epsilon, force=True, extra=self._monitor_line)
        self._report_speed(step)
        if not self.eval_history or self.eval_history[-1]["step"] != step:
            self.evaluate(step)
        last = self.eval_history[-1]
        save_checkpoint(self.run_dir / "final_model.pt", self._model_payload(step))
        mean, std = last["mean_return"], last["std_return"]
        self.log.message(f"eval over {int(last['episodes'])} episodes: {mean:.2f} +- {std:.2f}")
        self.log.message(f"run folder: {self.run_dir} (final_model.pt, eval.csv, tb/)")
        self.log.close()
        release_run_dir(self.run_dir)
