"""Run any training file over a grid of flags as Ray Tune trials: on this machine by default, on a cluster unchanged.

    python scripts/sweep.py algos/dqn_cartpole.py --env-id CartPole-v1 Acrobot-v1 --seed 1 2 3 \\
        --total-timesteps 500000 --output-dir sweeps/
    python scripts/sweep.py --resume sweeps/<sweep name>        # continue an interrupted sweep
    python scripts/sweep.py --address auto algos/...            # the same sweep on a running Ray cluster

Every flag after the training file goes to it. A flag given several values is an axis of the grid
(``--seed 1 2 3``); the sweep runs every combination. A flag whose own value holds spaces is quoted:
``--hidden "64 64" "256 256"`` is an axis of two values. A flag with no value (``--save-buffer``)
goes to every trial. These flags belong to the sweep itself: ``--output-dir`` (default
``sweeps``), ``--name`` (default: the file and the time), ``--address`` (a Ray cluster; default
``RAY_ADDRESS``, else a Ray started here with one CPU per trial; a ``host:port`` where no head
listens is one error line within seconds, before the sweep folder is made, and so is a Ray without
the cluster's authentication token), ``--max-concurrent`` (default:
as many trials as there are CPUs) and ``--resume``.

Each trial runs the training file itself, unchanged, in a subprocess with one torch thread:
``<output-dir>/<name>/runs/<trial>/`` is its usual run folder (``--output-dir`` and ``--run-name``
are set by the sweep) and ``.../logs/<trial>.log`` its output. Each row its evaluation appends
to ``eval.csv`` is reported to Tune as it is written. A trial that fails is reported with the
last line of its error and does not stop the others. ``--resume`` restores the sweep with Tune
and restarts each unfinished (or failed) trial from its run folder's latest checkpoint with
``--resume``, not from scratch: give the trials ``--checkpoint-freq`` (and ``--save-buffer`` for
exact continuation). On a cluster every machine needs this repository at the same path.

``--variant NAME: FLAGS`` (any number of them, each quoted) adds an axis of named variants: each
variant's flags are added to (or replace) the grid's in its trials, and the trial names start with
``variant=NAME``. One sweep is then an ablation table, e.g.
``--variant "base:" "no-target: --target-network-frequency 1" "mse: --loss mse"``.

Before any trial starts, an unknown flag or env id is one error line. At the end a table lists
every trial's last evaluation (the exit code is 1 if any trial failed); ``scripts/aggregate.py``
turns the sweep folder into tables.
"""

from __future__ import annotations

import csv
import ctypes
import importlib.util
import itertools
import json
import logging
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dqn_core.envs.common import did_you_mean, unknown_env_id  # noqa: E402
from dqn_core.errors import UsageError  # noqa: E402
from dqn_core.run import install_one_line_errors  # noqa: E402

OWN = {"--output-dir": 1, "--name": 1, "--address": 1, "--max-concurrent": 1, "--resume": 1, "--variant": None}
SET_BY_SWEEP = {"--output-dir", "--run-name", "--resume"}


def split_flags(words: list[str]) -> tuple[dict[str, list[str]], dict[str, list[str]], str | None]:
    """(the sweep's own options, the training file's flags with their values, the training file)."""
    own: dict[str, list[str]] = {}
    flags: dict[str, list[str]] = {}
    script = None
    current: list[str] | None = None
    for word in words:
        if word.startswith("--"):
            name, _, value = word.partition("=")
            target = own if name in OWN else flags
            if name in target:
                raise UsageError(f"{name} is given twice; give all its values once: {name} A B C")
            current = target[name] = [value] if value else []
        elif current is not None:
            current.append(word)
        elif script is None:
            script = word
        else:
            raise UsageError(f"unexpected {word!r} before the first flag; usage: sweep.py [options] FILE --flag V ...")
    for name, values in own.items():
        if OWN[name] is None and not values:
            raise UsageError(f"{name} takes one or more values")
        if OWN[name] is not None and len(values) != OWN[name]:
            raise UsageError(f"{name} takes one value, got {len(values)}")
    return own, flags, script


def training_args(script: Path) -> type:
    """The ``Args`` dataclass of a training file (its imports run, its loop does not)."""
    spec = importlib.util.spec_from_file_location("_swept", script)
    module = importlib.util.module_from_spec(spec)
    sys.modules["_swept"] = module  # tyro-style dataclasses resolve their annotations through the module
    spec.loader.exec_module(module)
    args = getattr(module, "Args", None)
    if not is_dataclass(args):
        raise UsageError(f"{script} has no Args dataclass; sweep a file from algos/")
    return args


def check_flags(script: Path, flags: dict[str, list[str]]) -> None:
    args = training_args(script)
    known = {}
    for f in fields(args):
        flag = "--" + f.name.replace("_", "-")
        known[flag] = f
        if f.type in (bool, "bool"):
            known["--no-" + f.name.replace("_", "-")] = f
    for name in flags:
        if name in SET_BY_SWEEP:
            raise UsageError(f"{name} is set by the sweep for each trial; leave it out")
        if name not in known:
            close = did_you_mean(name, list(known))
            hint = f"; did you mean {close}?" if close else ""
            raise UsageError(f"{script.name} has no flag {name}{hint}")
    for env_id in flags.get("--env-id", []):  # a known flag by now
        check_env_id(env_id)


def check_env_id(env_id: str) -> None:
    import gymnasium as gym

    from dqn_core.envs import register_all

    register_all()  # every family's ids whose engine is installed
    if env_id not in gym.registry and ":" not in env_id:  # "module:Id" registers itself when gym.make imports it
        raise unknown_env_id(env_id)


def grid(flags: dict[str, list[str]]) -> tuple[list[dict[str, list[str]]], list[str]]:
    """Every combination of the axes, each a {flag: [words]} for one trial, and the axes' flags."""
    fixed = {k: v for k, v in flags.items() if len(v) <= 1}
    axes = {k: v for k, v in flags.items() if len(v) > 1}
    combos = itertools.product(*axes.values()) if axes else [()]
    trials = []
    for combo in combos:
        chosen = {**fixed, **dict(zip(axes, combo, strict=True))}
        trials.append({k: (v if isinstance(v, list) else [v]) for k, v in chosen.items()})
    return trials, list(axes)


def parse_variants(values: list[str]) -> dict[str, dict[str, list[str]]]:
    """``["base:", "no-target: --target-network-frequency 1"]`` -> {name: {flag: [words]}}."""
    variants: dict[str, dict[str, list[str]]] = {}
    for value in values:
        name, colon, rest = value.partition(":")
        name = name.strip()
        if not colon or not name or any(c in name for c in " /="):
            raise UsageError(f"--variant {value!r}: write NAME: FLAGS, e.g. 'no-target: --target-network-frequency 1'")
        if name in variants:
            raise UsageError(f"--variant {name} is given twice")
        _, flags, script = split_flags(shlex.split(rest))
        if script is not None:
            raise UsageError(f"--variant {name}: {script!r} is not a flag")
        variants[name] = flags
    return variants


def trial_name(chosen: dict[str, list[str]], axes: list[str]) -> str:
    if not axes:
        return "run"
    parts = [f"{a.lstrip('-')}={'_'.join(' '.join(chosen[a]).split())}" for a in axes]
    return "__".join(parts).replace("/", "-")


def latest_checkpoint(run_dir: Path) -> Path | None:
    checkpoints = [p for p in (run_dir / "checkpoints").glob("*_steps.pt")]
    return max(checkpoints, key=lambda p: int(p.stem.split("_")[-2]), default=None)


def _die_with_parent() -> None:  # Linux: the training process ends when its trial's worker is killed
    try:
        ctypes.CDLL("libc.so.6").prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def run_trial(config: dict[str, Any]) -> None:
    """One Tune trial: the training file in a subprocess, each new eval.csv row reported to Tune."""
    from ray import tune

    config = config["spec"]
    runs, logs = Path(config["runs"]), Path(config["logs"])
    run_dir = runs / config["trial"]
    command = [sys.executable, config["script"], *config["argv"], "--output-dir", str(runs),
               "--run-name", config["trial"]]
    latest = latest_checkpoint(run_dir)
    if latest is not None:  # an interrupted trial: continue from its checkpoint, not from scratch
        command = [sys.executable, config["script"], "--resume", str(latest), "--output-dir", str(runs),
                   "--run-name", config["trial"]]
    logs.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT), DQN_PROGRESS_SECONDS="30")
    with (logs / f"{config['trial']}.log").open("a") as log:
        log.write("$ " + shlex.join(command) + "\n")
        log.flush()
        process = subprocess.Popen(command, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                                   preexec_fn=_die_with_parent if sys.platform == "linux" else None)
        reported = 0
        while True:
            done = process.poll() is not None
            rows = read_eval(run_dir / "eval.csv")
            for row in rows[reported:]:
                tune.report({**row, "trial": config["trial"]})
            reported = max(reported, len(rows))
            if done:
                break
            time.sleep(1.0)
    if process.returncode != 0:
        lines = (logs / f"{config['trial']}.log").read_text().strip().splitlines()
        errors = [line for line in lines if line.startswith("error:")] or lines[-1:] or ["no output"]
        raise RuntimeError(f"{config['trial']} exited with code {process.returncode}: {errors[-1]}")


def read_eval(path: Path) -> list[dict[str, float]]:
    if not path.is_file():
        return []
    with path.open() as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f) if row.get("episodes")]


def progress() -> Any:
    """A Tune callback that prints one line per evaluation and per failure (Tune's own tables stay off)."""
    from ray import tune

    class Progress(tune.Callback):
        def on_trial_result(self, iteration, trials, trial, result, **info):
            print(f"{result['trial']}: step {int(result['step'])}, eval {result['mean_return']:.2f}", flush=True)

        def on_trial_error(self, iteration, trials, trial, **info):
            print(f"{trial.config['spec']['trial']}: failed (its log: logs/{trial.config['spec']['trial']}.log)",
                  flush=True)

    return Progress()


def check_head(address: str, timeout: float = 5.0) -> None:
    """UsageError unless something listens at a ``host:port`` address: Ray itself would retry for minutes."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        return  # "auto", "ray://...", or a form Ray checks itself
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as err:
        reason = "timed out" if isinstance(err, TimeoutError) else err.strerror or type(err).__name__
        raise UsageError(f"no Ray head answers at {address} ({reason}); start one there with `ray start --head "
                         f"--port {port}`, or fix --address") from None


def check_token() -> None:
    """UsageError when this Ray joins clusters with token authentication (Ray 2.5x's default) but has no token:
    ``ray.init`` would abort the process with a C++ stack trace instead."""
    try:
        from ray._raylet import AuthenticationMode, AuthenticationTokenLoader, get_authentication_mode
        missing = get_authentication_mode() == AuthenticationMode.TOKEN and \
            not AuthenticationTokenLoader.instance().has_token(ignore_auth_mode=True)
    except Exception:  # an older Ray without token authentication, or one that moved these names
        return
    if missing:
        raise UsageError("this Ray joins clusters with token authentication and has no token: copy the head's "
                         "(`ray get-auth-token` there) to ~/.ray/auth_token or set RAY_AUTH_TOKEN; for a cluster "
                         "started with RAY_AUTH_MODE=disabled, set RAY_AUTH_MODE=disabled here too")


def start_ray(address: str | None) -> None:
    import ray

    address = address or os.environ.get("RAY_ADDRESS")
    if address:
        check_head(address)
        check_token()
        try:
            ray.init(address=address, log_to_driver=False, logging_level=logging.ERROR)
        except (ConnectionError, RuntimeError, ValueError) as err:  # e.g. "auto" with no cluster on this machine
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise UsageError(f"cannot join the Ray cluster at {address}: {first}") from None
    else:
        ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)


def result_name(result: Any) -> str:
    """A trial's grid name; a trial interrupted before it started has no config, only its Tune folder."""
    return ((result.config or {}).get("spec") or {}).get("trial") or Path(str(result.path)).name


def report(results: Any, sweep_dir: Path) -> int:
    failed = 0
    print("\n| trial | status | last eval step | mean return |\n|---|---|---|---|")
    for result in sorted(results, key=result_name):
        trial = result_name(result)
        metrics = result.metrics or {}
        last = f"{int(metrics.get('step', 0))} | {metrics.get('mean_return', float('nan')):.2f}"
        if result.error is not None:
            failed += 1
            message = str(result.error).replace("RuntimeError: ", "").strip().splitlines()
            line = next((m for m in reversed(message) if "exited with code" in m), message[-1] if message else "")
            print(f"| {trial} | failed: {line.strip()} | - | - |")
        elif metrics.get("done"):
            print(f"| {trial} | done | {last} |")
        else:  # the sweep was stopped before this trial finished
            failed += 1
            print(f"| {trial} | not finished | {last if 'step' in metrics else '- | -'} |")
    print(f"\nsweep folder: {sweep_dir} (runs/, logs/); resume with: python scripts/sweep.py --resume {sweep_dir}")
    return 1 if failed else 0


def plan(own: dict[str, list[str]], flags: dict[str, list[str]], script: str | None
         ) -> tuple[Path, Path, list[dict[str, Any]]]:
    """The training file, the sweep folder and every trial's command, checked before anything runs."""
    if script is None:
        raise UsageError("give the training file to sweep, e.g. sweep.py algos/dqn_cartpole.py --seed 1 2 3")
    path = (Path.cwd() / script).resolve()
    if not path.is_file():
        raise UsageError(f"no training file {script}")
    variants = parse_variants(own.get("--variant", [])) if "--variant" in own else {"": {}}
    for extra in variants.values():
        check_flags(path, {**flags, **extra})
    trials, axes = grid(flags)
    name = own.get("--name", [f"{path.stem}__{int(time.time())}"])[0]
    sweep_dir = (Path(own.get("--output-dir", ["sweeps"])[0]) / name).resolve()
    if sweep_dir.exists():
        raise UsageError(f"{sweep_dir} already exists; choose another --name, or continue it with --resume")
    configs = []
    for variant, extra in variants.items():
        for chosen in trials:
            chosen = {**chosen, **extra}  # a variant's flags replace the grid's
            argv = [word for flag, values in chosen.items() for word in [flag, *(w for v in values for w in v.split())]]
            name_of_trial = trial_name(chosen, axes)
            if variant:
                name_of_trial = f"variant={variant}" + ("" if name_of_trial == "run" else f"__{name_of_trial}")
            configs.append({"trial": name_of_trial, "script": str(path), "argv": argv,
                            "runs": str(sweep_dir / "runs"), "logs": str(sweep_dir / "logs")})
    return path, sweep_dir, configs


def main(words: list[str]) -> int:
    own, flags, script = split_flags(words)
    try:
        from ray import tune
    except ImportError:
        raise UsageError('Ray Tune is not installed; install it with: pip install -e ".[sweep]"') from None

    if "--resume" in own:
        sweep_dir = Path(own["--resume"][0]).resolve()
        if not (sweep_dir / "sweep.json").is_file():
            raise UsageError(f"{sweep_dir} is not a sweep folder (no sweep.json); give the folder a sweep printed")
        spec = json.loads((sweep_dir / "sweep.json").read_text())
        start_ray(own.get("--address", [None])[0])
        tuner = tune.Tuner.restore(str(sweep_dir), tune.with_resources(run_trial, {"cpu": 1}),
                                   resume_unfinished=True, restart_errored=True)
        print(f"resuming {len(spec['trials'])} trials of {sweep_dir}")
        return report(tuner.fit(), sweep_dir)
    path, sweep_dir, configs = plan(own, flags, script)
    start_ray(own.get("--address", [None])[0])  # before the folder: a cluster that cannot be reached leaves nothing
    sweep_dir.mkdir(parents=True)
    (sweep_dir / "sweep.json").write_text(json.dumps({"command": words, "trials": configs}, indent=2) + "\n")
    concurrent = int(own.get("--max-concurrent", [0])[0]) or None
    print(f"{len(configs)} trials of {path.name} into {sweep_dir}")
    tuner = tune.Tuner(
        tune.with_resources(run_trial, {"cpu": 1}),
        param_space={"spec": tune.grid_search(configs)},  # one grid point per trial, each with its whole command
        tune_config=tune.TuneConfig(max_concurrent_trials=concurrent),
        run_config=tune.RunConfig(name=sweep_dir.name, storage_path=str(sweep_dir.parent), verbose=0,
                                  callbacks=[progress()]),
    )
    return report(tuner.fit(), sweep_dir)


if __name__ == "__main__":
    install_one_line_errors()
    sys.exit(main(sys.argv[1:]))
