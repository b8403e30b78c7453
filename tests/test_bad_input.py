"""Bad input and faults give one clear line, never a traceback.

Every training file in algos/ and every script in scripts/ refuses each bad setting with
``dqn_core.errors.UsageError`` or ``CheckpointError``: one line that names the flag or the fix,
which the hook ``parse_args`` installs prints as ``error: ...`` on stderr before exiting with code
2. Settings no run can use are refused before any env, network or run folder is made.

Speed: a subprocess costs ~2 s of CPU, nearly all of it ``import torch``; on a busy 2-core machine
that is 3-4 s each. So every (file, case) pair is checked in this process, and a few cases run as
a user would run them:

- In-process, one table per file, generated from its own ``Args`` and the ranges beside its flags
  (``dqn_core.run.within``), so a new numeric flag is covered (or the suite fails because it has no
  range): for each numeric field, values just outside its range, and NaN for floats, typed through
  ``parse_args`` (in the core tier each family's DQN file and the scripts, in the slow tier every file),
  or set on the file's defaults and given to ``check_args`` (the other files, in the core tier). Then the
  cases that only fail together, the device checks and the env ids: each file's ``__main__`` block run
  with ``runpy``, from an empty working directory that must stay empty, with ``gymnasium.make`` made to
  fail so that a check that came too late would show.
- End to end, real subprocesses from the repository root (``E2E`` jobs): one flag case and one
  env-id case per family (classic, Atari), an unwritable ``--output-dir`` after the ALE has loaded a
  game, the checkpoint faults, and each script. Each must exit with code 2 and print exactly one
  stderr line, ``error: ...`` (no ALE banner, no warning), and leave its ``--output-dir`` empty.
  The autouse ``background`` fixture starts them when the module starts, ``WORKERS`` at a time,
  while the in-process tests run; the tests that read them come last. One of them (``E2E_IN_CORE``)
  is in the core tier, the others in the slow tier.

One tiny training run (in this process when the module starts, shared by the module) makes the checkpoint and model
files.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import importlib.util
import io
import random
import subprocess
import sys
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from types import ModuleType

import gymnasium as gym
import pytest
import torch

import dqn_core.run
import tests.fake_envs  # noqa: F401  (registers MultiDiscreteToy-v0 for the in-process env checks)
from dqn_core.errors import CheckpointError, UsageError
from dqn_core.run import Range, check_args, flag, numeric_fields, parse_args, within
from tests.helpers import ATARI, CLASSIC, ROOT, needs, run, run_in_process

ALIASES = {"algos/dqn_pokemon_red_pyboy.py"}  # runs dqn_pokemon_red.py itself (tests/test_pokemon.py)
SCRIPTS_WITH_ARGS = sorted({f"algos/{p.name}" for p in (ROOT / "algos").glob("*.py")} - ALIASES
                           | {"scripts/render.py", "scripts/evaluate.py"})
# flags a script cannot parse without
REQUIRED = {"scripts/render.py": ["--model", "m.pt"], "scripts/evaluate.py": ["--model", "m.pt"]}
TOY_ENV = "tests.fake_envs:MultiDiscreteToy-v0"  # gym.make imports tests/fake_envs.py, which registers it
WORKERS = 2  # subprocesses at once: the suite may share a busy machine
TORCH_ADVICE = ("weights_only set to False", "arbitrary code execution", "will likely succeed")


# -- the cases ---------------------------------------------------------------------------------------------------------

@functools.cache
def script_module(path: str) -> ModuleType:
    """A file imported under a name of its own; its ``__main__`` block does not run."""
    spec = importlib.util.spec_from_file_location(f"bad_input_{Path(path).stem}", ROOT / path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # tyro reads the field types and docstrings through the module
    spec.loader.exec_module(module)
    return module


def out_of_range(valid: Range, is_int: bool) -> list[str]:
    """Values just outside a numeric flag's stated range, as they would be typed."""
    step = 1 if is_int else 0.5
    values = [valid.low if valid.above else valid.low - step]
    if valid.high is not None:
        values.append(valid.high + step)
    if not is_int:
        values.append(float("nan"))
    return [str(int(v)) if is_int else repr(float(v)) for v in values]


def args_class(path: str) -> type:
    return script_module(path).Args


# case -> (extra args, texts the error line must contain): settings each in range but impossible together, and
# the string flags
FLAGS = {
    "batch-gt-buffer": (["--batch-size", "64", "--buffer-size", "32"], ["--batch-size"]),
    "learning-starts-ge-total": (["--learning-starts", "100", "--total-timesteps", "100", "--batch-size", "32"],
                                 ["--learning-starts"]),
    # the first sample() would need more transitions than are stored
    "learning-starts-below-batch": (["--learning-starts", "10", "--batch-size", "32", "--buffer-size", "100",
                                     "--total-timesteps", "50"], ["--learning-starts"]),
    "run-name-with-a-path": (["--run-name", "../elsewhere"], ["--run-name", "without path separators"]),
    "exp-name-with-a-path": (["--exp-name", "a/b"], ["--exp-name"]),
    "device-unknown": (["--device", "tpu"], ["--device must be auto, cpu, cuda, cuda:N or mps, got 'tpu'"]),
    "swanlab": (["--swanlab"], ["--swanlab"]),
    "no-optimize-memory-usage": (["--no-optimize-memory-usage"], ["--no-optimize-memory-usage"]),
}
NEEDS = {"swanlab": "swanlab", "no-optimize-memory-usage": "optimize_memory_usage"}  # cases for flags few files have
FLAG_PAIRS = [(algo, case) for algo in CLASSIC + ATARI for case in FLAGS
              if NEEDS.get(case, "seed") in {f.name for f in dataclasses.fields(args_class(f"algos/{algo}.py"))}]

# case -> (extra args, texts): refused by pick_device, right after the flags, before any env
DEVICES = {
    "cuda-missing": (["--device", "cuda"], ["--device cuda was asked for but CUDA is not available"]),
    "cuda-index": (["--device", "cuda:3"], ["--device cuda:3"]),
    "mps-missing": (["--device", "mps"], ["MPS is not available"]),
}
DEVICE_PAIRS = [(algo, case) for algo in ("dqn_cartpole", "dueling_dqn_atari") for case in DEVICES]

# family -> case -> (env id, texts the error line must contain)
ENVS = {
    "classic": {
        "env-typo": ("CartPol-v1", ["unknown env id", "did you mean CartPole-v1"]),
        "box-actions": ("Pendulum-v1", ["DQN needs a Discrete action space; Pendulum-v1 has Box("]),
        "multidiscrete-actions": (TOY_ENV, ["DQN needs a Discrete action space", "MultiDiscrete"]),
        "atari-pixels": ("ALE/Pong-v5", ["image observations", "use algos/dqn_atari.py"]),
        "module-missing": ("nosuchpackage.envs:Foo-v0",
                           ["cannot import the module 'nosuchpackage.envs'", "PYTHONPATH"]),
    },
    "atari": {
        "env-typo": ("Pongg-v4", ["did you mean PongNoFrameskip-v4", "python scripts/list_envs.py"]),
        "not-atari": ("CartPole-v1", ["not an Atari game; use algos/dqn_cartpole.py"]),
    },
}


def family(algo: str) -> str:
    return "atari" if algo in ATARI else "classic"


ENV_PAIRS = [(algo, case) for algo in CLASSIC + ATARI for case in ENVS[family(algo)]]

# --resume of the shared CartPole checkpoint where it does not fit:
# case -> (file, extra args, texts the error line must contain, whether --output-dir is given)
INCOMPATIBLE = {
    "other-env": ("dqn_cartpole", ["--env-id", "Acrobot-v1"],
                  ["4-dim observations with 2 actions", "Acrobot-v1", "6-dim observations with 3 actions"], True),
    "other-env-no-output-dir": ("dqn_cartpole", ["--env-id", "Acrobot-v1"], ["Acrobot-v1"], False),
    "dueling": ("dueling_dqn_cartpole", [], ["algos/dqn_cartpole.py"], False),
    "double": ("double_dqn_cartpole", [], ["algos/dqn_cartpole.py"], True),
}
# Without --output-dir a resumed run writes where the checkpoint's run is: into the original run folder.


# -- helpers -----------------------------------------------------------------------------------------------------------

def error_line(result: subprocess.CompletedProcess) -> str:
    """The one stderr line, ``error: ...``, of a run that must have refused its input with exit code 2."""
    shown = f"exit code {result.returncode}\nstdout:\n{result.stdout}\nstderr:\n{result.stderr}"
    assert "Traceback" not in result.stderr + result.stdout, shown
    assert result.returncode == 2, shown
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), shown
    return lines[0]


def one_line(error: BaseException) -> str:
    message = str(error)
    assert message and "\n" not in message, repr(message)
    return message


def assert_mentions(line: str, *texts: str) -> None:
    for text in texts:
        assert text in line, f"{text!r} not in {line!r}"


def assert_no_torch_advice(line: str) -> None:
    line = line.replace("`", "")  # torch writes `weights_only` set to `False`
    for advice in TORCH_ADVICE:
        assert advice not in line, line


def assert_empty_or_absent(folder: Path) -> None:
    assert not folder.exists() or not any(folder.iterdir()), f"{folder} holds {sorted(folder.rglob('*'))}"


def digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def main(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Callable[..., None]:
    """``main(script, *args)`` runs the script's ``__main__`` block here, as ``python script args`` would, from
    ``tmp_path / "cwd"`` (which the test can check stays empty); its errors propagate instead of exiting."""
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    return run_in_process


def refusal(main: Callable[..., None], script: str, *args: str) -> str:
    """The one-line message of the UsageError or CheckpointError the script stops with."""
    with pytest.raises((UsageError, CheckpointError)) as refused:
        main(script, *args)
    return one_line(refused.value)


# -- subprocesses, run in the background ------------------------------------------------------------------------------

# job -> (needs the shared run, build); build(job folder, shared run getter) -> [script, *args]; it may write files
Build = Callable[[Path, Callable[[], dict]], list[str]]
JOBS: dict[str, tuple[bool, Build]] = {}


def job(key: str, needs_run: bool = False) -> Callable[[Build], Build]:
    def register(build: Build) -> Build:
        JOBS[key] = (needs_run, build)
        return build
    return register


def unwritable(folder: Path) -> Path:
    """A path under a regular file: not even root can make it (chmod would not stop root)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "a-file").write_text("not a folder\n")
    return folder / "a-file" / "sub"


# The end-to-end runs: (file, flag case) and (file, env case), one of each per family.
E2E_FLAGS = {  # job -> (file, args, texts the error line must contain)
    "dueling_dqn_cartpole-learning-starts-below-batch": ("dueling_dqn_cartpole", *FLAGS["learning-starts-below-batch"]),
    "dqn_atari-frame-stack": ("dqn_atari", ["--frame-stack", "0"], ["--frame-stack must be in [1, 64], got 0"]),
    "dqn_atari-buffer-beyond-memory": ("dqn_atari", ["--buffer-size", "1000000000"],
                                       ["a replay buffer of 1,000,000,000 transitions needs 7,",
                                        "largest --buffer-size"]),
}
E2E_IN_CORE = {"dqn_atari-frame-stack"}  # the core tier's one: a numeric flag's range, refused as a user sees it
E2E_ENVS = [("double_dqn_cartpole", "atari-pixels"), ("double_dqn_atari", "env-typo")]
E2E_UNWRITABLE = "dueling_dqn_atari"  # the run folder is made after the envs: the ALE has loaded a game

for _job, (_algo, _args, _) in E2E_FLAGS.items():
    job(_job)(lambda d, _, a=_algo, x=_args: [f"algos/{a}.py", *x, "--output-dir", f"{d}/out"])
for _algo, _case in E2E_ENVS:
    job(f"{_algo}-{_case}")(lambda d, _, a=_algo, c=_case: [f"algos/{a}.py", "--env-id", ENVS[family(a)][c][0],
                                                             "--output-dir", f"{d}/out"])
job(f"unwritable-{E2E_UNWRITABLE}")(lambda d, _: [f"algos/{E2E_UNWRITABLE}.py", "--buffer-size", "64", "--batch-size",
                                                  "32", "--output-dir", str(unwritable(d))])


@job("resume-random-bytes")
def _(folder: Path, _) -> list[str]:
    (folder / "random-bytes.pt").write_bytes(random.Random(0).randbytes(4096))
    return ["algos/dqn_cartpole.py", "--resume", str(folder / "random-bytes.pt"), "--output-dir", f"{folder}/out"]


# No --output-dir: a resume that went on would write into the original run folder.
job("resume-other-env", needs_run=True)(
    lambda d, shared: ["algos/dqn_cartpole.py", "--resume", str(shared()["checkpoint"]), "--env-id", "Acrobot-v1"])
job("render-missing-model")(lambda d, _: ["scripts/render.py", "--model", f"{d}/nope.pt", "--output", f"{d}/a.gif"])
job("evaluate-missing-model")(lambda d, _: ["scripts/evaluate.py", "--model", f"{d}/nope.pt"])
job("plot-no-run-folders")(lambda d, _: ["scripts/plot_curves.py", "--output", f"{d}/c.png"])
job("list-envs-no-match")(lambda d, _: ["scripts/list_envs.py", "--grep", "zzzz"])
job("list-envs-unknown-family")(lambda d, _: ["scripts/list_envs.py", "--family", "v6"])

# The cheapest real run: a checkpoint at step 20, a final model at 40, an eval.csv (one evaluation, at the end).
SHARED_RUN = ["--total-timesteps", "40", "--learning-starts", "16", "--buffer-size", "32", "--batch-size", "16",
              "--train-frequency", "4", "--eval-freq", "0", "--eval-episodes", "1", "--eval-max-steps", "20",
              "--checkpoint-freq", "20"]


def train(out: Path) -> dict:
    with contextlib.redirect_stdout(io.StringIO()):
        run_in_process("algos/dqn_cartpole.py", *SHARED_RUN, "--output-dir", str(out), "--run-name", "r")
    run_dir = out / "r"
    checkpoint = run_dir / "checkpoints" / "dqn_cartpole_20_steps.pt"
    assert checkpoint.is_file() and (run_dir / "final_model.pt").is_file() and (run_dir / "eval.csv").is_file()
    return {"out": out, "run_dir": run_dir, "checkpoint": checkpoint, "model": run_dir / "final_model.pt",
            "checkpoint_bytes": checkpoint.read_bytes(), "digests": digests(run_dir)}


class Background:
    """The subprocesses of the selected tests, ``WORKERS`` at a time, after the shared run (made here, in this
    process and thread, when a selected test needs it)."""

    def __init__(self, base: Path, keys: list[str], want_run: bool):
        self.base = base
        self.pool = ThreadPoolExecutor(max_workers=WORKERS)
        self.jobs: dict[str, Future] = {}
        self.run = train(base / "shared-run") if want_run or any(JOBS[key][0] for key in keys) else None
        for key in dict.fromkeys(keys):
            self.submit(key)

    def folder(self, key: str) -> Path:
        return self.base / key

    def shared_run(self) -> dict:
        if self.run is None:  # only from the main thread: the jobs that need it had it made before they started
            self.run = train(self.base / "shared-run")
        return self.run

    def submit(self, key: str) -> None:
        needs_run, build = JOBS[key]
        if needs_run:
            self.shared_run()

        def work() -> subprocess.CompletedProcess:
            folder = self.folder(key)
            folder.mkdir(parents=True)
            return run(*build(folder, self.shared_run))
        self.jobs[key] = self.pool.submit(work)

    def result(self, key: str) -> subprocess.CompletedProcess:
        if key not in self.jobs:
            self.submit(key)
        return self.jobs[key].result()


@pytest.fixture(scope="module", autouse=True)
def background(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    """Autouse, so the subprocesses run while the in-process tests do."""
    mine = [item for item in request.session.items if item.path == Path(__file__)]  # after -k / deselection
    params = [item.callspec.params for item in mine if hasattr(item, "callspec")]
    jobs = Background(tmp_path_factory.mktemp("bad_input"), [p["job"] for p in params if "job" in p],
                      want_run=any("shared" in item.fixturenames for item in mine))
    yield jobs
    jobs.pool.shutdown(cancel_futures=True)


@pytest.fixture(scope="module")
def shared(background: Background) -> dict:
    return background.shared_run()


# -- in-process: training files, flags and env ids (every file, every case) -------------------------------------------

@pytest.fixture
def no_envs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any env made from here on fails the test: the checks under test must come before."""
    def refuse(*args, **kwargs):
        raise AssertionError("an env was made before the bad input was refused")
    monkeypatch.setattr(gym, "make", refuse)


@pytest.mark.parametrize("algo", CLASSIC + ATARI)
def test_algo_flushes_denormals_then_parses_before_anything_else(main, monkeypatch: pytest.MonkeyPatch,
                                                               no_envs: None, algo: str):
    """What the in-process checks rely on, checked by behaviour: the loop is guarded by ``__main__``, and its first
    call, ``parse_args``, flushes denormals before it parses the flags (set after torch has started its worker
    threads, the flush does not reach them, and Adam's step stays ~14x slower: experiments/README.md, E1)."""
    calls = []
    monkeypatch.setattr(torch, "set_flush_denormal", lambda on: calls.append(("flush", on)))

    def parse(cls, **kwargs):
        calls.append(("parse", cls.__name__))
        raise UsageError("stop here")
    monkeypatch.setattr(dqn_core.run.tyro, "cli", parse)
    script_module(f"algos/{algo}.py")  # importing runs nothing
    assert calls == []
    with pytest.raises(UsageError, match="stop here"):
        main(f"algos/{algo}.py")
    assert calls[:2] == [("flush", True), ("parse", "Args")]  # (then the test helper resets the flush)


# Typing each value outside a range costs a parse (tyro, ~10 ms) per value, ~40 per file: each family's DQN file
# and the scripts are checked typed in the core tier, every file in the slow tier. In the core tier the other files'
# values are set on their Args and given to check_args, the check that parse_args ends with.
TYPED_IN_CORE = {f"algos/{name}.py" for name in ("dqn_cartpole", "dqn_atari", "dqn_vizdoom", "dqn_crafter",
                                                 "dqn_minatar", "dqn_minigrid", "dqn_pokemon_red",
                                                 "q_learning_gridworld")} | {"scripts/render.py", "scripts/evaluate.py"}
RANGE_CASES = [case for path in SCRIPTS_WITH_ARGS for case in (
    [pytest.param(path, True, id=f"{path}-typed", marks=() if path in TYPED_IN_CORE else pytest.mark.slow)]
    + ([] if path in TYPED_IN_CORE else [pytest.param(path, False, id=f"{path}-checked")]))]


@pytest.mark.parametrize(("path", "typed"), RANGE_CASES)
def test_every_numeric_flag_has_a_range_and_refuses_values_outside_it(monkeypatch: pytest.MonkeyPatch, path: str,
                                                                      typed: bool):
    """One table per file, from its own Args: each numeric flag's range (``within``) holds its default, --help
    shows it, and each value just outside it is one line naming the flag and the range (typed on the command line,
    or set on the defaults and checked by check_args)."""
    cls = args_class(path)
    monkeypatch.setattr(sys, "excepthook", sys.excepthook)  # parse_args installs its hook; undo it afterwards
    ranges = numeric_fields(cls)
    assert ranges and all(valid is not None for valid in ranges.values()), f"{path}: flags without a range"
    defaults = cls(*REQUIRED.get(path, [])[1:])
    kinds = {f.name: type(getattr(defaults, f.name)) for f in dataclasses.fields(cls)}
    monkeypatch.setattr(sys, "argv", [path, "--help"])
    with pytest.raises(SystemExit), contextlib.redirect_stdout(io.StringIO()) as shown:
        parse_args(cls)
    help_text = " ".join(shown.getvalue().replace("│", " ").split())
    failures = []
    for name, valid in ranges.items():
        if getattr(defaults, name) not in valid:
            failures.append(f"the default of {flag(name)} is outside its own range {valid.text}")
        if f"{flag(name)} " not in help_text or f"({valid.text}, default:" not in help_text:
            failures.append(f"--help does not show {flag(name)} with {valid.text}")
        for value in out_of_range(valid, kinds[name] is int):
            monkeypatch.setattr(sys, "argv", [path, *REQUIRED.get(path, []), flag(name), value])
            try:
                if typed:
                    parse_args(cls)
                else:
                    check_args(dataclasses.replace(defaults, **{name: kinds[name](value)}))
                failures.append(f"{flag(name)} {value} was accepted")
            except UsageError as refused:
                if one_line(refused) != f"{flag(name)} must be {valid.text}, got {value}":
                    failures.append(f"{flag(name)} {value}: {refused}")
    assert not failures, f"{path}: " + "; ".join(failures)


def test_a_numeric_flag_without_a_range_is_one_line_naming_the_file_and_the_flag(monkeypatch: pytest.MonkeyPatch):
    @dataclasses.dataclass
    class Args:
        seed: within(int, 0) = 1
        """seed"""
        frames: int = 4
        """a new flag whose range was forgotten"""

    monkeypatch.setattr(sys, "excepthook", sys.excepthook)
    monkeypatch.setattr(sys, "argv", ["algos/new_file.py"])
    with pytest.raises(UsageError) as refused:
        parse_args(Args)
    assert one_line(refused.value).startswith("tests/test_bad_input.py: --frames has no stated range; annotate it")


@pytest.mark.parametrize(("algo", "case"), FLAG_PAIRS)
def test_algo_rejects_bad_flag(main, no_envs: None, algo: str, case: str):
    args, texts = FLAGS[case]
    assert_mentions(refusal(main, f"algos/{algo}.py", *args), *texts)


@pytest.mark.parametrize(("algo", "case"), DEVICE_PAIRS)
def test_algo_rejects_a_device_it_cannot_use_before_any_env(main, no_envs: None, algo: str, case: str):
    if torch.cuda.is_available() or torch.backends.mps.is_available():
        pytest.skip("this machine has a GPU: the unavailable-device cases do not apply")
    args, texts = DEVICES[case]
    assert_mentions(refusal(main, f"algos/{algo}.py", *args), *texts)


@pytest.mark.parametrize(("algo", "case"), ENV_PAIRS)
def test_algo_rejects_bad_env_id(main, tmp_path: Path, algo: str, case: str):
    env_id, texts = ENVS[family(algo)][case]
    line = refusal(main, f"algos/{algo}.py", "--env-id", env_id, "--output-dir", str(tmp_path / "out"))
    assert_mentions(line, *texts)
    assert_empty_or_absent(tmp_path / "out")


@pytest.mark.parametrize("algo", CLASSIC + ATARI)
def test_unwritable_output_dir(main, tmp_path: Path, algo: str):
    folder = unwritable(tmp_path / "out")
    line = refusal(main, f"algos/{algo}.py", "--buffer-size", "64", "--batch-size", "32", "--output-dir", str(folder))
    assert_mentions(line, str(folder), "--output-dir")
    assert_empty_or_absent(tmp_path / "cwd")


# -- in-process: scripts -----------------------------------------------------------------------------------------------

def test_render_missing_model(main, tmp_path: Path):
    line = refusal(main, "scripts/render.py", "--model", str(tmp_path / "nope.pt"), "--output", str(tmp_path / "a.gif"))
    assert_mentions(line, str(tmp_path / "nope.pt"), "does not exist")
    assert not (tmp_path / "a.gif").exists()


def test_plot_curves_folder_without_eval_csv(main, tmp_path: Path):
    line = refusal(main, "scripts/plot_curves.py", str(tmp_path / "cwd"), "--output", str(tmp_path / "c.png"))
    assert_mentions(line, str(tmp_path / "cwd" / "eval.csv"))
    assert not (tmp_path / "c.png").exists()


def test_plot_curves_no_run_folders(main, tmp_path: Path):
    refusal(main, "scripts/plot_curves.py", "--output", str(tmp_path / "c.png"))
    assert not (tmp_path / "c.png").exists()


# -- in-process, with the shared run: checkpoints, resume, render, plot ---------------------------------------------

def test_checkpoints_load_with_weights_only(shared: dict):
    model = torch.load(shared["model"], map_location="cpu", weights_only=True)
    assert isinstance(model, dict) and "q_network" in model and model["algo"] == "dqn_cartpole"
    checkpoint = torch.load(shared["checkpoint"], map_location="cpu", weights_only=True)
    assert checkpoint["algo"] == "dqn_cartpole" and "args" in checkpoint
    assert sorted(checkpoint["parts"]) == ["buffer", "env", "optimizer", "q_network", "rng", "target_network"]


@pytest.mark.parametrize("kind", ["truncated", "random-bytes"])
def test_resume_unreadable_file(main, shared: dict, tmp_path: Path, kind: str):
    data = shared["checkpoint_bytes"]
    path = tmp_path / f"{kind}.pt"
    path.write_bytes(data[: len(data) // 2] if kind == "truncated" else random.Random(0).randbytes(4096))
    line = refusal(main, "algos/dqn_cartpole.py", "--resume", str(path), "--output-dir", str(tmp_path / "out"))
    assert_mentions(line, str(path), "unreadable")
    assert_no_torch_advice(line)
    assert_empty_or_absent(tmp_path / "out")
    assert_empty_or_absent(tmp_path / "cwd")
    assert shared["checkpoint"].read_bytes() == shared["checkpoint_bytes"]


@pytest.mark.parametrize("damage", ["flipped bytes", "cut chunk"])
def test_resume_with_a_corrupt_compressed_buffer(main, shared: dict, tmp_path: Path, damage: str):
    """A checkpoint torch reads whole, but one of its compressed buffer chunks is damaged: one line, no run folder."""
    from dqn_core.checkpoint import load_checkpoint, save_checkpoint
    from dqn_core.replay.buffers import ReplayBuffer

    saved = load_checkpoint(shared["checkpoint"])
    buffer = ReplayBuffer(32, (4,), seed=0)  # the shared run's buffer: CartPole's 4 numbers, --buffer-size 32
    for t in range(20):
        buffer.add(torch.rand(4).numpy(), torch.rand(4).numpy(), t % 2, 1.0, False, False)
    state = buffer.state_dict()
    chunk = state["next_obs"]["chunks"][0]
    if damage == "flipped bytes":
        chunk[len(chunk) // 2:] ^= 0x5A
    else:
        state["next_obs"]["chunks"][0] = chunk[: len(chunk) // 2]
    saved["parts"]["buffer"] = state
    path = tmp_path / "damaged.pt"
    save_checkpoint(path, saved)
    line = refusal(main, "algos/dqn_cartpole.py", "--resume", str(path), "--output-dir", str(tmp_path / "out"))
    assert_mentions(line, str(path), "unreadable", "buffer", "corrupt")
    assert_empty_or_absent(tmp_path / "out")
    assert_empty_or_absent(tmp_path / "cwd")


def test_resume_model_file(main, shared: dict, tmp_path: Path):
    line = refusal(main, "algos/dqn_cartpole.py", "--resume", str(shared["model"]),
                   "--output-dir", str(tmp_path / "out"))
    assert_mentions(line, str(shared["model"]), "not a training checkpoint")
    assert_empty_or_absent(tmp_path / "out")


@pytest.mark.parametrize("case", list(INCOMPATIBLE))
def test_resume_incompatible_touches_no_file(main, shared: dict, tmp_path: Path, case: str):
    """Refused in one line; neither the original run's files (config.json included) nor a new run folder."""
    algo, args, texts, with_output_dir = INCOMPATIBLE[case]
    out = ["--output-dir", str(tmp_path / "out")] if with_output_dir else []
    line = refusal(main, f"algos/{algo}.py", "--resume", str(shared["checkpoint"]), *args, *out)
    assert_mentions(line, *texts)
    assert digests(shared["run_dir"]) == shared["digests"]
    assert sorted(p.name for p in shared["out"].iterdir()) == ["r"]
    assert_empty_or_absent(tmp_path / "out")
    assert_empty_or_absent(tmp_path / "cwd")


@pytest.mark.parametrize("algo", ATARI)
def test_atari_algo_refuses_classic_checkpoint(main, shared: dict, tmp_path: Path, algo: str):
    # --resume takes its defaults from the checkpoint, so the Atari file is asked to make CartPole-v1
    line = refusal(main, f"algos/{algo}.py", "--resume", str(shared["checkpoint"]), "--output-dir", str(tmp_path / "o"))
    assert_mentions(line, "algos/dqn_cartpole.py")
    assert digests(shared["run_dir"]) == shared["digests"]
    assert_empty_or_absent(tmp_path / "o")


def test_render_bad_output_suffix(main, shared: dict, tmp_path: Path):
    line = refusal(main, "scripts/render.py", "--model", str(shared["model"]), "--output", str(tmp_path / "x.txt"))
    assert_mentions(line, "--output", ".gif", ".mp4")
    assert not (tmp_path / "x.txt").exists()


def test_render_model_on_other_env(main, shared: dict, tmp_path: Path):
    line = refusal(main, "scripts/render.py", "--model", str(shared["model"]), "--env-id", "Acrobot-v1",
                   "--output", str(tmp_path / "a.gif"))
    assert_mentions(line, str(shared["model"]), "Acrobot-v1")
    assert not (tmp_path / "a.gif").exists()


@needs("matplotlib")
def test_plot_curves_output_in_missing_folder(main, shared: dict, tmp_path: Path):
    main("scripts/plot_curves.py", str(shared["run_dir"]), "--output", str(tmp_path / "missing" / "c.png"))
    assert (tmp_path / "missing" / "c.png").is_file()


def test_plot_curves_output_unknown_format(main, shared: dict, tmp_path: Path):
    line = refusal(main, "scripts/plot_curves.py", str(shared["run_dir"]), "--output", str(tmp_path / "c.txt"))
    assert_mentions(line, ".png", ".svg", ".pdf")
    assert not (tmp_path / "c.txt").exists()


def test_plot_curves_return_range_must_be_ordered(main, shared: dict, tmp_path: Path):
    line = refusal(main, "scripts/plot_curves.py", str(shared["run_dir"]), "--return-range", "21", "-21",
                   "--output", str(tmp_path / "c.png"))
    assert_mentions(line, "--return-range needs LOW < HIGH, got 21 -21")
    assert not (tmp_path / "c.png").exists()


# -- end to end: the background subprocesses (last: they have run meanwhile) ----------------------------------------

@pytest.mark.parametrize("job", [pytest.param(job, marks=() if job in E2E_IN_CORE else pytest.mark.slow)
                                 for job in E2E_FLAGS])
def test_e2e_bad_flag(background: Background, job: str):
    assert_mentions(error_line(background.result(job)), *E2E_FLAGS[job][2])
    assert_empty_or_absent(background.folder(job) / "out")


@pytest.mark.slow
@pytest.mark.parametrize("job", [f"{algo}-{case}" for algo, case in E2E_ENVS])
def test_e2e_bad_env_id(background: Background, job: str):
    algo, case = next((a, c) for a, c in E2E_ENVS if job == f"{a}-{c}")
    assert_mentions(error_line(background.result(job)), *ENVS[family(algo)][case][1])  # one line: no ALE banner
    assert_empty_or_absent(background.folder(job) / "out")


@pytest.mark.slow
@pytest.mark.parametrize("job", [f"unwritable-{E2E_UNWRITABLE}"])
def test_e2e_unwritable_output_dir(background: Background, job: str):
    line = error_line(background.result(job))  # one line: the ALE banner of the game it loaded is silenced
    assert_mentions(line, str(background.folder(job) / "a-file" / "sub"), "--output-dir")


@pytest.mark.slow
@pytest.mark.parametrize("job", ["resume-random-bytes"])
def test_e2e_resume_unreadable_file(background: Background, job: str):
    line = error_line(background.result(job))
    assert_mentions(line, str(background.folder(job) / "random-bytes.pt"), "unreadable")
    assert_no_torch_advice(line)
    assert_empty_or_absent(background.folder(job) / "out")


@pytest.mark.slow
@pytest.mark.parametrize("job", ["resume-other-env"])
def test_e2e_failed_resume_touches_no_file(background: Background, shared: dict, job: str):
    assert_mentions(error_line(background.result(job)), "Acrobot-v1")
    assert digests(shared["run_dir"]) == shared["digests"]  # config.json included
    assert sorted(p.name for p in shared["out"].iterdir()) == ["r"]


@pytest.mark.slow
@pytest.mark.parametrize("job", ["render-missing-model", "evaluate-missing-model"])
def test_e2e_a_script_given_a_missing_model(background: Background, job: str):
    folder = background.folder(job)
    assert_mentions(error_line(background.result(job)), str(folder / "nope.pt"), "does not exist")
    assert not (folder / "a.gif").exists()


@pytest.mark.slow
@pytest.mark.parametrize("job", ["plot-no-run-folders"])
def test_e2e_plot_curves_no_run_folders(background: Background, job: str):
    error_line(background.result(job))
    assert not (background.folder(job) / "c.png").exists()


@pytest.mark.slow
@pytest.mark.parametrize("job", ["list-envs-no-match"])
def test_e2e_list_envs_no_match(background: Background, job: str):
    result = background.result(job)
    assert result.returncode == 0 and "Traceback" not in result.stderr, result.stderr
    lines = [line for line in result.stdout.splitlines() if line.strip()]
    assert lines[-1] == "# 0 ids" and all(line.startswith("#") for line in lines), lines


@pytest.mark.slow
@pytest.mark.parametrize("job", ["list-envs-unknown-family"])
def test_e2e_list_envs_unknown_family(background: Background, job: str):
    result = background.result(job)
    shown = f"exit code {result.returncode}\nstdout:\n{result.stdout[-300:]}\nstderr:\n{result.stderr}"
    assert result.returncode == 2 and error_line(result).startswith("error: --family 'v6' is not a family"), shown
    assert "atari, classic" in result.stderr and result.stdout == "", shown
