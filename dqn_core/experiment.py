"""Everything a long run needs around the DQN loop, called from each training file in a few lines.

    run = Experiment(args, algo, q_network, target_network, optimizer, buffer, env, eval_env, rng, device)
    obs, start = run.start()                    # a fresh reset, or the exact state of --resume
    for global_step in range(start, args.total_timesteps):
        ...                                     # act, step, store, train, sync target
        run.log_episode(global_step, info)      # full-game returns from info["episode"]
        run.log_train(global_step, loss, q_sa)  # every 100 steps; stops on a non-finite loss
        run.after_step(global_step + 1, obs, epsilon)  # progress, eval, checkpoints
    run.finish()                                # final eval, final model

Guarantees:

- Evaluation every ``eval_freq`` steps plays ``eval_episodes`` full games on ``eval_env`` (its own
  seed, the same games each time), greedy unless ``eval_epsilon`` > 0. Each result is appended to
  ``<run>/eval.csv`` (step, mean_return, std_return, mean_length, episodes), to TensorBoard, and
  printed as a table row. When the mean improves, ``<run>/best_model/best_model.pt`` is rewritten.
- Every ``checkpoint_freq`` steps ``<run>/checkpoints/<algo>_<step>_steps.pt`` is written
  atomically; ``save_buffer`` puts the replay buffer in it.
- ``resume`` continues exactly where the checkpoint was taken: networks, optimizer, step, RNG states
  (python, numpy, torch, the loop's generator, the buffer's), env state, episode count, eval history,
  and the buffer if it was saved. Without a saved buffer the run refills it for
  ``min(learning_starts, buffer_size)`` steps before training again.
- Model files (``best_model.pt``, ``final_model.pt``) hold ``{"q_network", "network", "env_id",
  "algo", "step"}``; ``load_model`` rebuilds the network from them (or from a full checkpoint).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import random
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from dqn_core.buffers import FrameReplayBuffer, ReplayBuffer
from dqn_core.checkpoint import load_checkpoint, save_checkpoint
from dqn_core.env_state import env_state, restorable, restore_env_state, state_fits
from dqn_core.errors import CheckpointError, TrainingDiverged, UsageError
from dqn_core.evaluation import evaluate
from dqn_core.networks import build_q_network
from dqn_core.run import RunLogger, make_run_dir

EVAL_COLUMNS = ("step", "mean_return", "std_return", "mean_length", "episodes")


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


def _describe(network: dict[str, Any]) -> str:
    kind = "dueling " if network.get("dueling") else ""
    if "in_channels" in network:
        return f"{kind}NatureCNN with {network['in_channels']} input frames and {network['n_actions']} actions"
    return f"{kind}MLP for {network['obs_dim']}-dim observations with {network['n_actions']} actions"


def check_compatible(saved: dict[str, Any], path: str | Path, algo: str, env_id: str, network: dict) -> None:
    """UsageError unless a checkpoint fits this script, env and network."""
    if saved.get("algo") != algo:
        raise UsageError(f"{path} was written by {saved.get('algo')}; load it with algos/{saved.get('algo')}.py")
    if saved.get("network") != network:
        raise UsageError(f"{path} holds a {_describe(saved['network'])}, but {env_id} needs a {_describe(network)}")


def load_model(path: str | Path, device: torch.device | str = "cpu") -> tuple[torch.nn.Module, dict[str, Any]]:
    """A Q-network (in eval mode) and its metadata from a model file or a full checkpoint."""
    saved = load_checkpoint(path, map_location=device)
    if "q_network" not in saved or "network" not in saved:
        raise CheckpointError(f"{path} is not a dqn model or checkpoint (no q_network inside)")
    q_network = build_q_network(saved["network"]).to(device)
    q_network.load_state_dict(saved["q_network"])
    return q_network.eval(), saved


class Experiment:
    def __init__(
        self,
        args: Any,
        algo: str,
        q_network: torch.nn.Module,
        target_network: torch.nn.Module,
        optimizer: torch.optim.Optimizer,
        buffer: ReplayBuffer | FrameReplayBuffer,
        env: gym.Env,
        eval_env: gym.Env,
        rng: np.random.Generator,
        device: torch.device,
    ):
        self.args, self.algo = args, algo
        self.q_network, self.target_network, self.optimizer = q_network, target_network, optimizer
        self.buffer, self.env, self.eval_env, self.rng, self.device = buffer, env, eval_env, rng, device
        self.learning_starts = args.learning_starts
        self.episodes = 0
        self.eval_history: list[dict[str, float]] = []
        self.best_mean = -math.inf
        self.obs: np.ndarray | None = None
        self.epsilon = 1.0
        self.started: tuple[int, float] = (0, time.time())  # (step, time) when this process began its loop
        self.learning_since: tuple[int, float] | None = None  # ... and when it first trained
        self.log: RunLogger
        self.run_dir: Path

    # -- start / resume -------------------------------------------------------------------------
    def _make_run_dir(self) -> None:
        a = self.args
        self.run_dir = make_run_dir(a, f"{a.env_id.replace('/', '-')}__{a.exp_name}__{a.seed}__{int(time.time())}")

    def start(self) -> tuple[np.ndarray, int]:
        if self.args.resume:
            return self._resume(self.args.resume)
        self._make_run_dir()
        self.log = RunLogger(self.run_dir, self.args.total_timesteps)
        obs, _ = self.env.reset(seed=self.args.seed)
        self.started = (0, time.time())
        return obs, 0

    def _resume(self, path: str) -> tuple[np.ndarray, int]:
        saved = load_checkpoint(path, map_location=self.device)
        check_compatible(saved, path, self.algo, self.args.env_id, self.q_network.config)
        if saved.get("nonfinite"):
            raise UsageError(f"{path} was saved after the loss became non-finite; resume an earlier checkpoint")
        if saved.get("env") is not None and restorable(self.env) and not state_fits(self.env, _numpy(saved["env"])):
            raise CheckpointError(f"{path} holds the env state of differently built wrappers (an older dqn version?); "
                                  "resume it with the version that wrote it")
        self._make_run_dir()  # only now: a checkpoint that does not fit must not touch any run folder
        self.q_network.load_state_dict(saved["q_network"])
        self.target_network.load_state_dict(saved["target_network"])
        self.optimizer.load_state_dict(saved["optimizer"])
        step = int(saved["step"])
        rngs = _numpy(saved["rng"])
        random.setstate((rngs["python"][0], tuple(rngs["python"][1]), rngs["python"][2]))
        np.random.set_state(rngs["numpy"])
        torch.set_rng_state(saved["rng"]["torch"].cpu())
        if torch.cuda.is_available() and "cuda" in saved["rng"]:
            torch.cuda.set_rng_state_all([s.cpu() for s in saved["rng"]["cuda"]])
        self.rng.bit_generator.state = rngs["loop"]
        if saved.get("buffer") is not None:
            self.buffer.load_state_dict(_numpy(saved["buffer"]))
        else:
            self.buffer.rng.bit_generator.state = rngs["buffer"]
            self.learning_starts = step + min(self.args.learning_starts, self.args.buffer_size)
        self.episodes = int(saved["episodes"])
        self.eval_history = [dict(row) for row in saved["eval_history"]]
        self.best_mean = float(saved["best_mean"])
        self._rewrite_eval_csv()
        self.log = RunLogger(self.run_dir, self.args.total_timesteps, start_step=step, purge_step=step)
        if saved.get("env") is not None and restorable(self.env):
            restore_env_state(self.env, _numpy(saved["env"]))
            obs = _numpy(saved["obs"])
        else:
            obs, _ = self.env.reset(seed=self.args.seed + step)
        self.log.message(f"resumed from {path} at step {step}")
        self.started = (step, time.time())
        return obs, step

    # -- during the loop ------------------------------------------------------------------------
    def log_episode(self, step: int, info: dict[str, Any]) -> None:
        if "episode" in info:
            self.episodes += 1
            self.log.episode(step, info["episode"]["r"], info["episode"]["l"])

    def log_train(self, step: int, loss: torch.Tensor, q_sa: torch.Tensor) -> None:
        if self.learning_since is None:
            self.learning_since = (step, time.time())
        if step % 100 != 0:
            return
        loss_value, q_value = loss.item(), q_sa.mean().item()
        if not (math.isfinite(loss_value) and math.isfinite(q_value)):
            path = self._checkpoint(step, nonfinite=True)
            fixes = "a lower --learning-rate, --loss huber"
            if "max_grad_norm" in vars(self.args):
                fixes += ", --max-grad-norm 10"
            raise TrainingDiverged(
                f"non-finite TD loss ({loss_value}) or mean Q ({q_value}) at step {step}; likely cause: a learning "
                f"rate too high or unclipped rewards (try {fixes}); state saved to {path}"
            )
        self.log.scalar("losses/td_loss", loss_value, step)
        self.log.scalar("losses/q_values", q_value, step)

    def after_step(self, step: int, obs: np.ndarray, epsilon: float) -> None:
        self.obs, self.epsilon = obs, epsilon
        if step % 100 == 0:
            self.log.scalar("charts/epsilon", epsilon, step)
        if self.args.eval_freq and step % self.args.eval_freq == 0:
            self.evaluate(step)
        if self.args.checkpoint_freq and step % self.args.checkpoint_freq == 0:
            self._checkpoint(step)
        self.log.progress(step, epsilon)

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
        self.log.last_eval = result.mean
        if len(self.eval_history) == 1:
            self.log.message("| Training Steps | Mean Eval Return | Std Dev | Mean Episode Length |")
        self.log.message(f"| {step:>14} | {result.mean:>16.2f} | {result.std:>7.2f} | {result.mean_length:>19.1f} |")
        if result.mean > self.best_mean:
            self.best_mean = result.mean
            self._save_or_warn(self.run_dir / "best_model" / "best_model.pt", self._model_payload(step))

    def _model_payload(self, step: int) -> dict[str, Any]:
        return {"q_network": self.q_network.state_dict(), "network": self.q_network.config,
                "env_id": self.args.env_id, "algo": self.algo, "step": step}

    def _checkpoint(self, step: int, nonfinite: bool = False) -> Path:
        rng = {
            "python": list(random.getstate()),
            "numpy": np.random.get_state(legacy=False),
            "torch": torch.get_rng_state(),
            "loop": self.rng.bit_generator.state,
            "buffer": self.buffer.rng.bit_generator.state,
        }
        if torch.cuda.is_available():
            rng["cuda"] = torch.cuda.get_rng_state_all()
        state = self._model_payload(step) | {
            "target_network": self.target_network.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "args": dataclasses.asdict(self.args),
            "rng": rng,
            "env": env_state(self.env) if restorable(self.env) else None,
            "obs": self.obs,
            "episodes": self.episodes,
            "eval_history": self.eval_history,
            "best_mean": self.best_mean,
            "buffer": self.buffer.state_dict() if self.args.save_buffer else None,
            "nonfinite": nonfinite,
        }
        suffix = "_nonfinite" if nonfinite else ""
        path = self.run_dir / "checkpoints" / f"{self.algo}_{step}_steps{suffix}.pt"
        self._save_or_warn(path, state)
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
        self.log.progress(step, self.epsilon, force=True)
        self._report_speed(step)
        if not self.eval_history or self.eval_history[-1]["step"] != step:
            self.evaluate(step)
        last = self.eval_history[-1]
        save_checkpoint(self.run_dir / "final_model.pt", self._model_payload(step))
        mean, std = last["mean_return"], last["std_return"]
        self.log.message(f"eval over {last['episodes']} episodes: {mean:.2f} +- {std:.2f}")
        self.log.message(f"run folder: {self.run_dir} (final_model.pt, eval.csv, tb/)")
        self.log.close()
