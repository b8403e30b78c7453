"""Running the training files and scripts as a user would: in a subprocess, or in this process (faster)."""

from __future__ import annotations

import importlib.util
import os
import runpy
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from dqn_core.envs import families

ROOT = Path(__file__).resolve().parents[1]

# Tiny settings: every phase of the loop (random play, training, target sync, eval, checkpoint)
# happens within a few hundred steps.
CLASSIC_TINY = ["--total-timesteps", "600", "--learning-starts", "200", "--buffer-size", "500", "--batch-size", "32",
                "--train-frequency", "2", "--target-network-frequency", "100", "--eval-freq", "300",
                "--eval-episodes", "2", "--checkpoint-freq", "300"]
ATARI_TINY = ["--total-timesteps", "240", "--learning-starts", "80", "--buffer-size", "200", "--batch-size", "8",
              "--target-network-frequency", "50", "--eval-freq", "120", "--eval-episodes", "1",
              "--eval-max-steps", "30", "--checkpoint-freq", "120"]
CLASSIC = ["dqn_cartpole", "double_dqn_cartpole", "dueling_dqn_cartpole", "nstep_dqn_cartpole", "per_dqn_cartpole",
           "rainbow_cartpole", "drqn_cartpole"]
ATARI = ["dqn_atari", "double_dqn_atari", "dueling_dqn_atari", "nstep_dqn_atari", "per_dqn_atari", "rainbow_atari"]
VIZDOOM = ["dqn_vizdoom"]
CRAFTER = ["dqn_crafter"]
TINY = {**{algo: CLASSIC_TINY for algo in CLASSIC}, **{algo: ATARI_TINY for algo in ATARI + VIZDOOM + CRAFTER}}


def run(script: str, *args: str, timeout: float = 240,
        env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """``python script args`` from the repository root; ``env`` adds to (or, with "", removes from) the environment."""
    env = {k: v for k, v in {**os.environ, **(env or {}), "PYTHONPATH": str(ROOT), "DQN_PROGRESS_SECONDS": "0.5"}
           .items() if v != ""}
    return subprocess.run([sys.executable, script, *args], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


def run_in_process(script: str, *args: str) -> None:
    """Runs ``script``'s ``__main__`` block here, as ``python script args`` would; its errors propagate."""
    saved_argv, saved_hook = sys.argv, sys.excepthook
    sys.argv = [script, *args]
    try:
        runpy.run_path(str(ROOT / script), run_name="__main__")
    finally:
        sys.argv, sys.excepthook = saved_argv, saved_hook  # parse_args installs its one-line hook
        torch.set_flush_denormal(False)  # the training files flush denormals; the rest of the suite must not


def load_benchmark(name: str, monkeypatch):
    """``benchmarks/<name>.py`` as a module, its imports and path changes undone after the test."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    bench = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, bench)  # its dataclasses look themselves up there
    monkeypatch.setattr(sys, "path", list(sys.path))  # it puts benchmarks/ (and scripts/) on the path
    spec.loader.exec_module(bench)
    return bench


# the optional tools the tests use beyond the env families: module -> the extra of pyproject.toml that installs it
TOOLS = {"ray": "sweep", "Box2D": "box2d", "matplotlib": "plot", "zstandard": "compress", "rliable": "rliable",
         "pygame": "render"}


def missing_extra(name: str) -> str | None:
    """The extra to install for ``name`` when it is missing, else None: ``name`` is a family of the registry
    (``dqn_core.envs.families()``: its ``missing_extra()``) or a module of ``TOOLS``."""
    family = next((f for f in families() if f.name == name), None)
    if family is not None:
        return family.missing_extra()
    if name not in TOOLS:
        raise ValueError(f"needs({name!r}): neither a family ({', '.join(f.name for f in families())}) nor a tool "
                         f"of tests/helpers.py's TOOLS ({', '.join(TOOLS)})")
    return TOOLS[name] if importlib.util.find_spec(name) is None else None


def needs(*names: str) -> pytest.MarkDecorator:
    """Skip unless each family or tool is installed, naming the extra that installs it (the core tier runs without
    any extra): "needs the 'minatar' extra: pip install -e '.[minatar]'"."""
    absent = sorted({extra for extra in map(missing_extra, names) if extra is not None})
    reason = "; ".join(f"needs the '{extra}' extra: pip install -e '.[{extra}]'" for extra in absent)
    return pytest.mark.skipif(bool(absent), reason=reason)


def anonymous_bytes() -> int:
    """This process's anonymous resident memory (RssAnon): what a second copy of an array would add to."""
    status = Path("/proc/self/status").read_text()
    return int(next(line for line in status.splitlines() if line.startswith("RssAnon:")).split()[1]) * 1024
