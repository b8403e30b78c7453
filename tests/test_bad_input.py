"""Bad input and faults give one clear line, never a traceback.

Every training file in algos/ and every script in scripts/ is run as a user would run it (a real
subprocess from the repository root) with one bad setting at a time. Each must exit with code 2 and
print exactly one stderr line, ``error: ...``, that names the flag or the fix. Settings no run can
use are refused before any env, network or run folder is made, so the ``--output-dir`` each
training file gets stays empty.

Speed: a subprocess costs ~1.5 s (mostly ``import torch``), and there are 90. The 69 flag tests
need no fixture: the autouse ``prefetched`` queues their subprocesses when the module starts and
runs them two at a time while the other tests run theirs; the flag tests come last and read the
results. One short training run, shared by the module, makes the checkpoint and model files.
"""

from __future__ import annotations

import hashlib
import os
import random
import subprocess
import sys
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
CLASSIC = ["dqn_cartpole", "double_dqn_cartpole", "dueling_dqn_cartpole"]
ATARI = ["dqn_atari", "double_dqn_atari", "dueling_dqn_atari"]
TOY_ENV = "tests.fake_envs:MultiDiscreteToy-v0"  # gym.make imports tests/fake_envs.py, which registers it
WORKERS = 2  # subprocesses at once: the suite may share a busy machine


def run(script: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    return subprocess.run([sys.executable, script, *args], cwd=ROOT, env=dict(os.environ, PYTHONPATH=path),
                          capture_output=True, text=True, timeout=timeout)


def error_line(result: subprocess.CompletedProcess, alone: bool = True) -> str:
    """The one ``error: ...`` line of a run that must have refused its input with exit code 2.

    ``alone=False`` allows other stderr lines before it: the ALE prints a banner on stderr when a
    game is loaded, so an error found after an Atari env was made comes after two banner lines.
    """
    shown = f"exit code {result.returncode}\nstdout:\n{result.stdout}\nstderr:\n{result.stderr}"
    assert "Traceback" not in result.stderr + result.stdout, shown
    assert result.returncode == 2, shown
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error: ")]
    assert len(errors) == 1 and lines[-1] == errors[0], shown
    if alone:
        assert lines == errors, shown
    return errors[0]


def assert_mentions(line: str, *texts: str) -> None:
    for text in texts:
        assert text in line, f"{text!r} not in {line!r}"


def assert_empty_or_absent(folder: Path) -> None:
    assert not folder.exists() or not any(folder.iterdir()), f"{folder} holds {sorted(folder.rglob('*'))}"


def digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


# -- the cases: (id, extra args, texts the error line must contain) --------------------------------------------------

EVERY_ALGO = [
    ("batch-gt-buffer", ["--batch-size", "64", "--buffer-size", "32"], ["--batch-size"]),
    ("learning-starts-ge-total", ["--learning-starts", "100", "--total-timesteps", "100"], ["--learning-starts"]),
    ("gamma", ["--gamma", "1.5"], ["--gamma"]),
    ("eval-freq", ["--eval-freq", "-5"], ["--eval-freq"]),
    ("checkpoint-freq", ["--checkpoint-freq", "-1"], ["--checkpoint-freq"]),
    ("eval-episodes", ["--eval-episodes", "0"], ["--eval-episodes"]),
]
CLASSIC_ONLY = [
    ("env-typo", ["--env-id", "CartPol-v1"], ["unknown env id", "did you mean CartPole-v1"]),
    ("box-actions", ["--env-id", "Pendulum-v1"], ["DQN needs a Discrete action space; Pendulum-v1 has Box("]),
    ("multidiscrete-actions", ["--env-id", TOY_ENV], ["DQN needs a Discrete action space", "MultiDiscrete"]),
    ("atari-pixels", ["--env-id", "ALE/Pong-v5"], ["image observations", "use algos/dqn_atari.py"]),
]
ATARI_ONLY = [
    ("env-typo", ["--env-id", "Pongg-v4"], ["did you mean PongNoFrameskip-v4", "python scripts/list_envs.py"]),
    ("frame-stack", ["--frame-stack", "0"], ["--frame-stack"]),
    ("not-atari", ["--env-id", "CartPole-v1"], ["not an Atari game; use algos/dqn_cartpole.py"]),
    ("swanlab", ["--swanlab"], ["--swanlab"]),
    ("no-optimize-memory-usage", ["--no-optimize-memory-usage"], ["--no-optimize-memory-usage"]),
]
# Errors found once the env is made, after the ALE may have printed its banner.
AFTER_ENV = {"atari-pixels"}

ALGO_CASES = [
    pytest.param(algo, args, texts, case, id=f"{algo}-{case}")
    for algos, cases in ((CLASSIC, EVERY_ALGO + CLASSIC_ONLY), (ATARI, EVERY_ALGO + ATARI_ONLY))
    for algo in algos
    for case, args, texts in cases
]


# -- fixtures ----------------------------------------------------------------------------------------------------------

class Prefetch:
    """Subprocesses started ahead of the tests that read them, ``WORKERS`` at a time, in test order."""

    def __init__(self, base: Path):
        self.base = base
        self.pool = ThreadPoolExecutor(max_workers=WORKERS)
        self.jobs: dict[str, Future] = {}

    def folder(self, test_id: str) -> Path:
        """The --output-dir of one test (test ids hold '[', ']' and '/', fine in a path but not nice)."""
        return self.base / test_id.replace("/", "_").replace("[", "_").replace("]", "")

    def submit(self, test_id: str, script: str, *args: str) -> None:
        self.jobs[test_id] = self.pool.submit(run, script, *args)

    def result(self, test_id: str) -> subprocess.CompletedProcess:
        return self.jobs[test_id].result()


def unwritable(folder: Path) -> Path:
    """A path under a regular file: not even root can make it (chmod would not stop root)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "a-file").write_text("not a folder\n")
    return folder / "a-file" / "sub"


@pytest.fixture(scope="module", autouse=True)
def prefetched(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    """Queues the subprocess of every selected flag test; autouse, so they run while the tests before them do."""
    jobs = Prefetch(tmp_path_factory.mktemp("bad_input"))
    for item in request.session.items:  # the tests that will run, in order, after -k / deselection
        if item.path != Path(__file__) or not hasattr(item, "callspec"):
            continue
        params, out = item.callspec.params, jobs.folder(item.name)
        if item.originalname == "test_algo_rejects_bad_input":
            jobs.submit(item.name, f"algos/{params['algo']}.py", *params["args"], "--output-dir", str(out))
        elif item.originalname == "test_unwritable_output_dir":
            jobs.submit(item.name, f"algos/{params['algo']}.py", "--buffer-size", "64", "--batch-size", "32",
                        "--output-dir", str(unwritable(out)))
    yield jobs
    jobs.pool.shutdown(cancel_futures=True)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The cheapest real run: a checkpoint at step 200, a final model at 400, an eval.csv."""
    out = tmp_path_factory.mktemp("trained")
    result = run("algos/dqn_cartpole.py", "--total-timesteps", "400", "--learning-starts", "100", "--buffer-size",
                 "200", "--batch-size", "16", "--eval-freq", "0", "--eval-episodes", "1", "--checkpoint-freq", "200",
                 "--output-dir", str(out), "--run-name", "r", timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    run_dir = out / "r"
    checkpoint = run_dir / "checkpoints" / "dqn_cartpole_200_steps.pt"
    assert checkpoint.is_file() and (run_dir / "final_model.pt").is_file()
    return {"run_dir": run_dir, "checkpoint": checkpoint, "model": run_dir / "final_model.pt",
            "checkpoint_bytes": checkpoint.read_bytes(), "digests": digests(run_dir)}


@pytest.fixture(scope="module")
def unreadable(trained: dict, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """--resume of a truncated checkpoint and of random bytes: kind -> (path, result, output dir)."""
    folder = tmp_path_factory.mktemp("unreadable")
    data = trained["checkpoint_bytes"]
    files = {"truncated": data[: len(data) // 2], "random-bytes": random.Random(0).randbytes(4096)}
    results = {}
    for kind, content in files.items():
        path = folder / f"{kind}.pt"
        path.write_bytes(content)
        out = folder / f"out-{kind}"
        results[kind] = (path, run("algos/dqn_cartpole.py", "--resume", str(path), "--output-dir", str(out)), out)
    return results


# -- training files: a flag combination check_args misses --------------------------------------------------------

@pytest.mark.xfail(reason="check_args lets --learning-starts < --batch-size through: the first sample() raises "
                          "ValueError with a traceback (exit 1) and leaves a run folder", strict=True)
def test_learning_starts_below_batch_size(tmp_path: Path):
    result = run("algos/dqn_cartpole.py", "--total-timesteps", "50", "--learning-starts", "10", "--batch-size", "32",
                 "--buffer-size", "100", "--eval-freq", "0", "--eval-episodes", "1", "--output-dir", str(tmp_path))
    # Either refused up front (exit 2, one line naming a flag) or trained once enough transitions are stored.
    assert "Traceback" not in result.stderr, result.stderr
    if result.returncode != 0:
        assert_mentions(error_line(result), "--batch-size")
        assert_empty_or_absent(tmp_path)


# -- training files: checkpoints ---------------------------------------------------------------------------------------

def test_checkpoints_load_with_weights_only(trained: dict):
    for path in (trained["checkpoint"], trained["model"]):
        state = torch.load(path, map_location="cpu", weights_only=True)
        assert isinstance(state, dict) and "q_network" in state and state["algo"] == "dqn_cartpole"
    assert "args" in torch.load(trained["checkpoint"], map_location="cpu", weights_only=True)


@pytest.mark.parametrize("kind", ["truncated", "random-bytes"])
def test_resume_unreadable_file(trained: dict, unreadable: dict, kind: str):
    path, result, out = unreadable[kind]
    assert_mentions(error_line(result), str(path), "unreadable")
    assert_empty_or_absent(out)
    assert trained["checkpoint"].read_bytes() == trained["checkpoint_bytes"]


@pytest.mark.xfail(reason="load_checkpoint keeps only torch's first line, which for a corrupt file says re-running "
                          "torch.load with weights_only=False 'will likely succeed'", strict=True)
def test_resume_random_bytes_gives_no_unsafe_advice(unreadable: dict):
    _, result, _ = unreadable["random-bytes"]
    assert "weights_only" not in error_line(result)


def test_resume_model_file(trained: dict, tmp_path: Path):
    result = run("algos/dqn_cartpole.py", "--resume", str(trained["model"]), "--output-dir", str(tmp_path))
    assert_mentions(error_line(result), str(trained["model"]), "not a training checkpoint")
    assert_empty_or_absent(tmp_path)


INCOMPATIBLE = [
    pytest.param("dqn_cartpole", ["--env-id", "Acrobot-v1"],
                 ["4-dim observations with 2 actions", "Acrobot-v1", "6-dim observations with 3 actions"], id="env"),
    pytest.param("dueling_dqn_cartpole", [], ["algos/dqn_cartpole.py"], id="dueling"),
    pytest.param("double_dqn_cartpole", [], ["algos/dqn_cartpole.py"], id="double"),
    pytest.param("dqn_atari", [], ["algos/dqn_cartpole.py"], id="atari"),
]


@pytest.mark.parametrize(("algo", "args", "texts"), INCOMPATIBLE)
def test_resume_incompatible(trained: dict, tmp_path: Path, algo: str, args: list[str], texts: list[str]):
    result = run(f"algos/{algo}.py", "--resume", str(trained["checkpoint"]), *args, "--output-dir", str(tmp_path))
    assert_mentions(error_line(result), *texts)
    assert trained["checkpoint"].read_bytes() == trained["checkpoint_bytes"]


@pytest.mark.xfail(reason="Experiment.__init__ (make_run_dir) writes <output_dir>/<run_name>/config.json before "
                          "_resume checks the checkpoint; without --output-dir that is the original run's "
                          "config.json, overwritten with the rejected settings", strict=True)
def test_failed_resume_leaves_the_run_folder_alone(trained: dict):
    result = run("algos/dqn_cartpole.py", "--resume", str(trained["checkpoint"]), "--env-id", "Acrobot-v1")
    assert result.returncode == 2, result.stderr
    assert digests(trained["run_dir"]) == trained["digests"]


@pytest.mark.xfail(reason="make_run_dir runs before _resume's compatibility check, so a refused resume leaves "
                          "<output-dir>/<run_name>/config.json behind", strict=True)
def test_failed_resume_makes_no_run_folder(trained: dict, tmp_path: Path):
    result = run("algos/dqn_cartpole.py", "--resume", str(trained["checkpoint"]), "--env-id", "Acrobot-v1",
                 "--output-dir", str(tmp_path))
    error_line(result)
    assert_empty_or_absent(tmp_path)


# -- scripts -----------------------------------------------------------------------------------------------------------

def test_render_missing_model(tmp_path: Path):
    model = tmp_path / "nope.pt"
    result = run("scripts/render.py", "--model", str(model), "--output", str(tmp_path / "a.gif"))
    assert_mentions(error_line(result), str(model), "does not exist")
    assert not (tmp_path / "a.gif").exists()


def test_render_bad_output_suffix(trained: dict, tmp_path: Path):
    result = run("scripts/render.py", "--model", str(trained["model"]), "--output", str(tmp_path / "x.txt"))
    assert_mentions(error_line(result), "--output", ".gif", ".mp4")
    assert not (tmp_path / "x.txt").exists()


def test_render_model_on_other_env(trained: dict, tmp_path: Path):
    result = run("scripts/render.py", "--model", str(trained["model"]), "--env-id", "Acrobot-v1",
                 "--output", str(tmp_path / "a.gif"))
    assert_mentions(error_line(result), str(trained["model"]), "Acrobot-v1")
    assert not (tmp_path / "a.gif").exists()


def test_plot_curves_folder_without_eval_csv(tmp_path: Path):
    result = run("scripts/plot_curves.py", str(tmp_path), "--output", str(tmp_path / "c.png"))
    assert_mentions(error_line(result), str(tmp_path / "eval.csv"))
    assert not (tmp_path / "c.png").exists()


PLOT_BUGS = [
    pytest.param(True, "missing/c.png", id="output-in-missing-folder",
                 marks=pytest.mark.xfail(reason="fig.savefig raises FileNotFoundError: traceback, exit 1",
                                         strict=True)),
    pytest.param(True, "c.txt", id="output-unknown-format",
                 marks=pytest.mark.xfail(reason="fig.savefig raises ValueError 'Format txt is not supported': "
                                                "traceback, exit 1", strict=True)),
    pytest.param(False, "c.png", id="no-run-folders",
                 marks=pytest.mark.xfail(reason="with no RUN_DIRS it writes an empty figure and exits 0", strict=True)),
]


@pytest.mark.parametrize(("with_run", "output"), PLOT_BUGS)
def test_plot_curves_bad_input(trained: dict, tmp_path: Path, with_run: bool, output: str):
    runs = [str(trained["run_dir"])] if with_run else []
    result = run("scripts/plot_curves.py", *runs, "--output", str(tmp_path / output))
    # Refused in one line, or (a missing output folder) made and the figure written.
    assert "Traceback" not in result.stderr, result.stderr
    if result.returncode != 0 or not with_run:
        error_line(result)


def test_list_envs_no_match():
    result = run("scripts/list_envs.py", "--grep", "zzzz")
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    lines = [line for line in result.stdout.splitlines() if line.strip()]
    assert lines == ["# 0 ids; pass one to algos/dqn_atari.py --env-id"]


@pytest.mark.xfail(reason="--family is a plain str: an unknown value silently lists every id, exit 0", strict=True)
def test_list_envs_unknown_family():
    result = run("scripts/list_envs.py", "--family", "v6")
    assert "Traceback" not in result.stderr
    assert result.returncode == 2 and "--family" in result.stderr, result.stdout[-300:] + result.stderr


# -- training files: flags (last in the file: ``prefetched`` has run them meanwhile) ----------------------------------

@pytest.mark.parametrize(("algo", "args", "texts", "case"), ALGO_CASES)
def test_algo_rejects_bad_input(prefetched: Prefetch, request: pytest.FixtureRequest, algo, args, texts, case):
    line = error_line(prefetched.result(request.node.name), alone=case not in AFTER_ENV)
    assert_mentions(line, *texts)
    assert_empty_or_absent(prefetched.folder(request.node.name))


@pytest.mark.parametrize("algo", CLASSIC + ATARI)
def test_unwritable_output_dir(prefetched: Prefetch, request: pytest.FixtureRequest, algo):
    # The folder is made after the envs; for Atari the ALE banner comes first on stderr.
    line = error_line(prefetched.result(request.node.name), alone=algo in CLASSIC)
    assert_mentions(line, str(prefetched.folder(request.node.name) / "a-file" / "sub"), "--output-dir")
