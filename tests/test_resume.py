"""Resume (every file, with and without a saved buffer), run folders, kill -9 recovery, full-game evaluation,
safe checkpoint writes, the divergence stop."""

from __future__ import annotations

import copy
import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

import tests.fake_envs  # noqa: F401  (registers DriftToy-v0)
from dqn_core.checkpoint import load_checkpoint, save_checkpoint, unpack
from dqn_core.envs.atari import make_atari_env
from dqn_core.envs.classic import make_classic_env
from dqn_core.envs.common import episode_stats
from dqn_core.errors import CheckpointError, TrainingDiverged, UsageError
from dqn_core.evaluation import evaluate
from dqn_core.experiment import Experiment
from dqn_core.networks import NatureCNN, QNetwork
from dqn_core.replay.buffers import ReplayBuffer
from tests.helpers import ATARI, CLASSIC, ROOT, TINY, anonymous_bytes, run, run_in_process

pytestmark = pytest.mark.slow

CARTPOLE = ["--total-timesteps", "2000", "--learning-starts", "500", "--buffer-size", "1000", "--batch-size", "32",
            "--train-frequency", "2", "--target-network-frequency", "100", "--eval-freq", "1000",
            "--eval-episodes", "2", "--checkpoint-freq", "1000", "--torch-deterministic", "--device", "cpu"]


def weights(path):
    saved = load_checkpoint(path)
    return saved["q_network"] if "q_network" in saved else saved["parts"]["q_network"]


def same_weights(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def without_buffer(path: Path, out: Path) -> Path:
    """A copy of a checkpoint as if it had been saved without --save-buffer."""
    saved = load_checkpoint(path)
    saved["parts"]["buffer"] = None
    save_checkpoint(out, saved)
    return out


# -- every training file resumes both ways ------------------------------------------------------------------------

@pytest.mark.parametrize("with_buffer", [True, False], ids=["saved-buffer", "no-buffer"])
@pytest.mark.parametrize("algo", CLASSIC + ATARI)
def test_every_file_resumes_with_and_without_a_saved_buffer(tiny_runs, tmp_path, capsys, algo, with_buffer):
    """Each file's tiny run (``tiny_runs``, uninterrupted, with the buffer in its checkpoints) resumed halfway."""
    base = tiny_runs.run_dir(algo)
    half = {**{a: 300 for a in CLASSIC}, **{a: 120 for a in ATARI}}[algo]
    checkpoint = base / "checkpoints" / f"{algo}_{half}_steps.pt"
    if not with_buffer:
        checkpoint = without_buffer(checkpoint, tmp_path / "no_buffer.pt")
    capsys.readouterr()
    run_in_process(f"algos/{algo}.py", "--resume", str(checkpoint), "--output-dir", str(tmp_path), "--run-name", "r")
    out = capsys.readouterr().out
    resumed = weights(tmp_path / "r" / "final_model.pt")
    if with_buffer:  # exact: the same weights and evaluations as the run that was never interrupted
        assert f"at step {half}: replay buffer restored" in out and "env restored mid-episode" in out
        assert same_weights(resumed, weights(base / "final_model.pt"))
        assert (tmp_path / "r" / "eval.csv").read_text() == (base / "eval.csv").read_text()
    else:  # a new episode, the buffer refilled, then training again
        assert f"at step {half}: the checkpoint holds no replay buffer" in out
        assert not same_weights(resumed, weights(checkpoint))


def test_cpu_runs_repeat_exactly_without_torch_deterministic(tmp_path):
    """What --torch-deterministic's help says: on the CPU a seed alone makes a run repeat exactly."""
    for name in ("a", "b"):
        run_in_process("algos/dqn_cartpole.py", *TINY["dqn_cartpole"], "--no-torch-deterministic", "--device", "cpu",
                       "--output-dir", str(tmp_path), "--run-name", name)
    assert same_weights(weights(tmp_path / "a" / "final_model.pt"), weights(tmp_path / "b" / "final_model.pt"))


def test_n_step_1_is_plain_dqn_bit_for_bit(tmp_path):
    for algo, extra in (("dqn_cartpole", []), ("nstep_dqn_cartpole", ["--n-step", "1"])):
        run_in_process(f"algos/{algo}.py", *TINY[algo], *extra, "--device", "cpu", "--output-dir", str(tmp_path),
                       "--run-name", algo)
    assert same_weights(weights(tmp_path / "dqn_cartpole" / "final_model.pt"),
                        weights(tmp_path / "nstep_dqn_cartpole" / "final_model.pt"))


def test_cartpole_half_plus_resume_equals_uninterrupted_bit_for_bit(tmp_path):
    """The same as above, end to end in subprocesses, as a user runs it."""
    whole = run("algos/dqn_cartpole.py", *CARTPOLE, "--save-buffer", "--output-dir", str(tmp_path), "--run-name", "a")
    assert whole.returncode == 0, whole.stderr[-2000:]
    half = tmp_path / "a" / "checkpoints" / "dqn_cartpole_1000_steps.pt"
    resumed = run("algos/dqn_cartpole.py", "--resume", str(half), "--run-name", "b")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "resumed from" in resumed.stdout and "at step 1000: replay buffer restored" in resumed.stdout
    assert same_weights(weights(tmp_path / "a" / "final_model.pt"), weights(tmp_path / "b" / "final_model.pt"))
    assert (tmp_path / "a" / "eval.csv").read_text() == (tmp_path / "b" / "eval.csv").read_text()


def test_atari_resume_without_a_saved_buffer_starts_a_new_game(tmp_path):
    """The long Pong command saves no buffer; its checkpoints must resume (they once failed on the first add)."""
    args = ["--total-timesteps", "400", "--learning-starts", "100", "--buffer-size", "300", "--batch-size", "8",
            "--eval-freq", "0", "--eval-episodes", "1", "--eval-max-steps", "20", "--checkpoint-freq", "200",
            "--device", "cpu"]
    whole = run("algos/dqn_atari.py", *args, "--output-dir", str(tmp_path), "--run-name", "a")
    assert whole.returncode == 0, whole.stderr[-2000:]
    half = tmp_path / "a" / "checkpoints" / "dqn_atari_200_steps.pt"
    saved = load_checkpoint(half)
    assert saved["parts"]["buffer"] is None and saved["parts"]["env"]["captured"]["ale"].dtype == torch.uint8
    rest = run("algos/dqn_atari.py", "--resume", str(half), "--run-name", "b")
    assert rest.returncode == 0, rest.stderr[-2000:]
    assert "holds no replay buffer" in rest.stdout and "a new episode starts" in rest.stdout
    assert not same_weights(weights(tmp_path / "b" / "final_model.pt"), saved["parts"]["q_network"])
    # An env state from differently built wrappers (an older layer order) stops a resume in one line.
    buffered = run("algos/dqn_atari.py", *args, "--save-buffer", "--output-dir", str(tmp_path), "--run-name", "c")
    assert buffered.returncode == 0, buffered.stderr[-2000:]
    saved = load_checkpoint(tmp_path / "c" / "checkpoints" / "dqn_atari_200_steps.pt")
    wrappers = saved["parts"]["env"]["wrappers"]
    wrappers[5], wrappers[6] = wrappers[6], wrappers[5]
    save_checkpoint(tmp_path / "old.pt", saved)
    old = run("algos/dqn_atari.py", "--resume", str(tmp_path / "old.pt"), "--run-name", "d")
    assert old.returncode == 2
    assert old.stderr.strip().splitlines() == [f"error: {tmp_path / 'old.pt'} holds the env state of differently "
                                               "built wrappers (an older dqn version?); resume it with the version "
                                               "that wrote it"]
    assert not (tmp_path / "d").exists()


def test_an_env_that_cannot_be_restored_starts_a_new_episode_after_the_saved_buffer(tmp_path, capsys):
    toy = "tests.fake_envs:DriftToy-v0"  # episodes of 20 steps; its state cannot be captured, like LunarLander's
    args = ["--env-id", toy, "--total-timesteps", "60", "--learning-starts", "16", "--batch-size", "8",
            "--buffer-size", "100", "--eval-freq", "0", "--eval-max-steps", "30", "--checkpoint-freq", "30",
            "--save-buffer", "--output-dir", str(tmp_path)]
    run_in_process("algos/dqn_cartpole.py", *args, "--run-name", "a")
    checkpoint = tmp_path / "a" / "checkpoints" / "dqn_cartpole_30_steps.pt"
    assert load_checkpoint(checkpoint)["parts"]["env"] is None
    capsys.readouterr()
    run_in_process("algos/dqn_cartpole.py", "--resume", str(checkpoint), "--run-name", "b")
    assert "replay buffer restored (30 transitions); this env cannot be restored, a new episode starts" \
        in capsys.readouterr().out
    def saved_buffer(run: str) -> dict[str, np.ndarray]:
        state = load_checkpoint(tmp_path / run / "checkpoints" / "dqn_cartpole_60_steps.pt")["parts"]["buffer"]
        return {name: unpack(state[name]) for name in ("obs", "truncated", "terminated")}

    uninterrupted, resumed = saved_buffer("a"), saved_buffer("b")
    # step 30 was 10 steps into an episode: the resumed buffer marks it cut off there, then a new episode starts
    assert not uninterrupted["truncated"][29] and resumed["truncated"][29] and not resumed["terminated"][29]
    assert resumed["obs"][30].tolist() == [0.0, 0.0] and uninterrupted["obs"][30][0] == 10.0


def test_a_checkpoint_of_the_older_layout_is_refused_in_one_line(tmp_path):
    save_checkpoint(tmp_path / "v1.pt", {"q_network": {}, "network": {}, "algo": "dqn_cartpole", "args": {},
                                         "step": 5, "buffer": None})
    with pytest.raises(CheckpointError, match="older version of dqn .checkpoint format 1, this version reads 2"):
        run_in_process("algos/dqn_cartpole.py", "--resume", str(tmp_path / "v1.pt"), "--output-dir", str(tmp_path))


def test_a_checkpoint_whose_optimizer_has_other_parameter_groups_is_refused_in_one_line(tmp_path):
    """rainbow_atari.py's optimizer had one group before --head-lr-scale and has two since."""
    tiny = ["--total-timesteps", "300", "--learning-starts", "100", "--batch-size", "32", "--buffer-size", "300",
            "--eval-freq", "0", "--eval-episodes", "1", "--checkpoint-freq", "200", "--output-dir", str(tmp_path)]
    run_in_process("algos/dqn_cartpole.py", *tiny, "--run-name", "a")
    saved = load_checkpoint(tmp_path / "a" / "checkpoints" / "dqn_cartpole_200_steps.pt")
    group = saved["parts"]["optimizer"]["param_groups"][0]
    saved["parts"]["optimizer"]["param_groups"] = [dict(group, params=group["params"][:2]),
                                                   dict(group, params=group["params"][2:])]
    save_checkpoint(tmp_path / "split.pt", saved)
    with pytest.raises(CheckpointError, match=r"split.pt holds an optimizer with parameter groups of \[2, 4\] "
                                              r"tensors, this run's has \[6\] \(an older dqn version\?\); resume"):
        run_in_process("algos/dqn_cartpole.py", "--resume", str(tmp_path / "split.pt"), "--run-name", "b")
    assert not (tmp_path / "b").exists()


# -- run folders ----------------------------------------------------------------------------------------------------

def test_resume_never_overwrites_later_training(tiny_runs, tmp_path, capsys):
    """An earlier checkpoint branches off only into a new folder; the latest one continues its own run."""
    source = tiny_runs.run_dir("dqn_cartpole")
    out = tmp_path / "runs"
    shutil.copytree(source, out / "r")  # a run folder that has moved since it was written
    first = out / "r" / "checkpoints" / "dqn_cartpole_300_steps.pt"
    before = {p: p.read_bytes() for p in (out / "r").rglob("*") if p.is_file()}
    with pytest.raises(UsageError) as refused:
        run_in_process("algos/dqn_cartpole.py", "--resume", str(first))
    assert str(refused.value) == (f"{first} is at step 300, but its run folder already holds later training "
                                  "(dqn_cartpole_600_steps.pt, final_model.pt); pass --run-name <new folder> to "
                                  "branch off from it")
    assert before == {p: p.read_bytes() for p in (out / "r").rglob("*") if p.is_file()}
    run_in_process("algos/dqn_cartpole.py", "--resume", str(first), "--run-name", "branch")
    assert (out / "branch" / "final_model.pt").is_file()  # the folder is the checkpoint's, even though it moved
    # The latest checkpoint continues its run in place; eval rows written after it are done again.
    latest = out / "r" / "checkpoints" / "dqn_cartpole_600_steps.pt"
    (out / "r" / "final_model.pt").unlink()
    with (out / "r" / "eval.csv").open("a") as f:
        f.write("900,1.0,0.0,1.0,2\n")  # as if a killed run had evaluated once more
    capsys.readouterr()
    run_in_process("algos/dqn_cartpole.py", "--resume", str(latest), "--total-timesteps", "900")
    assert "run folder: " + str(out / "r") in capsys.readouterr().out
    with (out / "r" / "eval.csv").open() as f:
        assert [int(row["step"]) for row in csv.DictReader(f)] == [300, 600, 900]
    # A new run never writes into a folder that holds a run.
    with pytest.raises(UsageError, match="already holds a run; choose another --run-name"):
        run_in_process("algos/dqn_cartpole.py", *TINY["dqn_cartpole"], "--output-dir", str(out), "--run-name", "r")


def test_kill_9_then_resume_loses_at_most_one_checkpoint_interval(tmp_path):
    args = [*CARTPOLE, "--total-timesteps", "40000", "--eval-freq", "0", "--checkpoint-freq", "2000",
            "--output-dir", str(tmp_path), "--run-name", "k"]
    env = dict(os.environ, PYTHONPATH=str(ROOT), DQN_PROGRESS_SECONDS="0.1")
    proc = subprocess.Popen([sys.executable, "algos/dqn_cartpole.py", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    checkpoints = tmp_path / "k" / "checkpoints"
    deadline = time.time() + 180
    while time.time() < deadline and len(list(checkpoints.glob("*_steps.pt"))) < 2:
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    out, _ = proc.communicate()
    reached = max(int(line.split("/")[0].split()[-1]) for line in out.splitlines() if line.startswith("step"))
    latest = max(checkpoints.glob("*_steps.pt"), key=lambda p: int(p.stem.split("_")[-2]))
    latest_step = int(latest.stem.split("_")[-2])
    assert reached - latest_step <= 2000 + 100  # + one progress interval of slack in what was printed
    assert not list(checkpoints.glob(".*.tmp"))  # no half-written file took a checkpoint's name
    resumed = run("algos/dqn_cartpole.py", "--resume", str(latest), "--total-timesteps", str(latest_step + 2000))
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert (tmp_path / "k" / "final_model.pt").is_file()
    with (tmp_path / "k" / "eval.csv").open() as f:
        steps = [int(r["step"]) for r in csv.DictReader(f)]
    assert steps == [latest_step + 2000]


def test_a_saved_buffer_is_read_from_the_file_not_copied_into_memory(tmp_path):
    """Checkpoints are memory-mapped: loading one holds no second copy of a saved buffer (7.2 GB at 1M)."""
    save_checkpoint(tmp_path / "big.pt", {"parts": {"buffer": {"frames": np.ones(200 * 2**20, np.uint8)}}})
    before = anonymous_bytes()
    frames = load_checkpoint(tmp_path / "big.pt")["parts"]["buffer"]["frames"]
    assert anonymous_bytes() - before < 20 * 2**20
    assert int(frames[-1]) == 1 and frames.shape == (200 * 2**20,)


# -- evaluation, writes, divergence -------------------------------------------------------------------------------

def test_eval_plays_full_games_through_life_losses():
    env = make_atari_env("BreakoutNoFrameskip-v4", seed=0)
    stats = episode_stats(env)

    resets = []
    base_reset = stats.env.reset

    def counting_reset(**kwargs):
        resets.append(stats.env.unwrapped.ale.lives())
        return base_reset(**kwargs)

    stats.env.reset = counting_reset
    result = evaluate(env, NatureCNN(4), episodes=2, device=torch.device("cpu"), epsilon=1.0, seed=3)
    # One real reset per game (plus the next one's): life losses did not restart the game.
    assert len(resets) == 3
    assert len(result.returns) == 2 and all(length > 0 for length in result.lengths)
    # A game of Breakout lasts through all 5 lives, far longer than one life does.
    assert min(result.lengths) > 5 * 4 * 20
    # A capped game counts what it scored so far; the next one is a new game, not the capped one's next life.
    capped = evaluate(env, NatureCNN(4), episodes=2, device=torch.device("cpu"), epsilon=1.0, seed=3, max_steps=30)
    assert capped.lengths[0] < min(result.lengths) and len(resets) == 3 + 3
    with pytest.raises(ValueError, match="max_steps >= 1"):
        evaluate(env, NatureCNN(4), episodes=1, device=torch.device("cpu"), max_steps=0)


def test_a_failing_write_never_replaces_a_good_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, {"x": np.arange(5)})
    good = path.read_bytes()

    def broken_save(obj, f):
        f.write(b"PK\x03\x04 half a zip")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(CheckpointError, match="ckpt.pt.*No space left"):
        save_checkpoint(path, {"x": np.arange(6)})
    assert path.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.pt"]  # the temp file was removed
    with pytest.raises(CheckpointError, match="cannot write checkpoint in"):
        save_checkpoint(tmp_path / "ckpt.pt" / "sub" / "x.pt", {"x": 1})  # a folder under a file


@dataclass
class _Args:
    env_id: str = "CartPole-v1"
    exp_name: str = "t"
    seed: int = 0
    output_dir: str = ""
    run_name: str | None = "r"
    learning_starts: int = 200
    buffer_size: int = 1000
    total_timesteps: int = 1000
    eval_freq: int = 0
    eval_episodes: int = 1
    eval_epsilon: float = 0.0
    eval_max_steps: int = 10
    checkpoint_freq: int = 0
    save_buffer: bool = False
    resume: str | None = None


def _cartpole_experiment(tmp_path):
    """An Experiment around a fresh CartPole network, for driving its log and check calls by hand."""
    net = QNetwork(4, 2)
    env = make_classic_env("CartPole-v1")
    parts = {"q_network": net, "target_network": copy.deepcopy(net), "optimizer": torch.optim.Adam(net.parameters()),
             "rng": np.random.default_rng(0), "env": env, "buffer": ReplayBuffer(10, (4,))}
    exp = Experiment(_Args(output_dir=str(tmp_path)), "dqn_cartpole", parts, make_classic_env("CartPole-v1"),
                     torch.device("cpu"))
    return exp, env


def test_grad_norm_max_is_the_largest_norm_since_the_previous_log(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    exp, env = _cartpole_experiment(tmp_path)
    exp.start()
    obs, _ = env.reset(seed=0)
    for step, norm in zip(range(1, 301), [3.0, 40.0, 2.0] * 50 + [1.0, 0.5] * 75, strict=True):
        exp.log_train(torch.tensor(1.0), torch.tensor([0.5]), torch.tensor(norm))
        exp.after_step(step, obs, 1.0)
    exp.log_train(torch.tensor(1.0), torch.tensor([0.5]))  # a file without the norm: nothing to log at 400
    exp.after_step(400, obs, 1.0)
    exp.log.close()
    events = EventAccumulator(str(tmp_path / "r" / "tb")).Reload()
    points = [(e.step, e.value) for e in events.Scalars("losses/grad_norm_max")]
    assert points == [(100, 40.0), (200, 40.0), (300, 1.0)]  # 101-150 hold 40s; 201-300 at most 1


def test_non_finite_loss_stops_with_a_marked_checkpoint(tmp_path):
    exp, env = _cartpole_experiment(tmp_path)
    assert exp.start() == 0
    obs, _ = env.reset(seed=0)
    exp.log_train(torch.tensor(1.0), torch.tensor([0.5]))
    exp.after_step(100, obs, 1.0)  # finite: fine
    # The check runs every 100 steps whatever the train frequency: an update at step 137 is checked at 200.
    exp.log_train(torch.tensor(float("nan")), torch.tensor([0.5]))
    exp.after_step(150, obs, 1.0)
    obs = env.step(0)[0]
    with pytest.raises(TrainingDiverged, match="by step 200.*learning rate"):
        exp.after_step(200, obs, 1.0)
    marked = tmp_path / "r" / "checkpoints" / "dqn_cartpole_200_steps_nonfinite.pt"
    saved = load_checkpoint(marked)
    assert saved["nonfinite"] is True and saved["step"] == 200
    assert np.array_equal(saved["run"]["obs"].numpy(), obs)  # the obs the env was at, as in any checkpoint
    result = run("algos/dqn_cartpole.py", "--resume", str(marked))
    assert result.returncode == 2 and "non-finite" in result.stderr and "Traceback" not in result.stderr


def test_an_env_state_fits_a_fresh_env_whatever_gymnasiums_checker_holds():
    """The PassiveEnvChecker keeps the first reset's output until a step is checked; that is no part of the state,
    in checkpoints written before it was left out (they held its None) or after."""
    from dqn_core.env_state import env_state, restore_env_state, state_fits

    env = make_classic_env("CartPole-v1")
    env.reset(seed=0)
    for _ in range(3):
        env.step(0)
    state = env_state(env)
    older = copy.deepcopy(state)
    for attributes in older["wrappers"]:
        attributes.setdefault("_previous_data", None)
    expected = [env.step(a)[0] for a in (1, 0, 1)]
    for saved in (state, older):
        fresh = make_classic_env("CartPole-v1")
        fresh.reset(seed=1)  # the checker now holds this reset's output
        assert state_fits(fresh, saved)
        restore_env_state(fresh, saved)
        assert all(np.array_equal(fresh.step(a)[0], obs) for a, obs in zip((1, 0, 1), expected, strict=True))


def test_checkpoints_do_not_change_what_a_run_learns(tmp_path):
    """scripts/aggregate.py groups runs that differ only in --checkpoint-freq and --save-buffer: they learn alike."""
    at = CARTPOLE.index("--checkpoint-freq")
    flags = CARTPOLE[:at] + CARTPOLE[at + 2:]
    plain = run("algos/dqn_cartpole.py", *flags, "--checkpoint-freq", "0", "--output-dir", str(tmp_path),
                "--run-name", "a")
    saving = run("algos/dqn_cartpole.py", *flags, "--checkpoint-freq", "300", "--save-buffer", "--output-dir",
                 str(tmp_path), "--run-name", "b")
    assert plain.returncode == 0 and saving.returncode == 0, (plain.stderr + saving.stderr)[-2000:]
    assert any((tmp_path / "b" / "checkpoints").iterdir())
    assert same_weights(weights(tmp_path / "a" / "final_model.pt"), weights(tmp_path / "b" / "final_model.pt"))
    assert (tmp_path / "a" / "eval.csv").read_text() == (tmp_path / "b" / "eval.csv").read_text()


def test_a_resume_keeps_the_optimizer_settings_of_its_command_line(tmp_path):
    """--resume with --learning-rate (or --adam-eps) changed trains on with the new value, Adam's moments restored;
    with nothing changed the settings are the checkpoint's."""
    args = [*CARTPOLE, "--total-timesteps", "1200", "--checkpoint-freq", "600", "--eval-freq", "0", "--save-buffer"]
    run_in_process("algos/rainbow_cartpole.py", *args, "--output-dir", str(tmp_path), "--run-name", "a")
    half = tmp_path / "a" / "checkpoints" / "rainbow_cartpole_600_steps.pt"
    saved = load_checkpoint(half)["parts"]["optimizer"]
    for name, extra, lr, eps in (("same", [], saved["param_groups"][0]["lr"], saved["param_groups"][0]["eps"]),
                                 ("changed", ["--learning-rate", "3e-3", "--adam-eps", "1e-3"], 3e-3, 1e-3)):
        run_in_process("algos/rainbow_cartpole.py", "--resume", str(half), *extra, "--output-dir", str(tmp_path),
                       "--run-name", name)
        end = load_checkpoint(tmp_path / name / "checkpoints" / "rainbow_cartpole_1200_steps.pt")["parts"]["optimizer"]
        assert [(g["lr"], g["eps"]) for g in end["param_groups"]] == [(lr, eps)]
        steps = {int(s["step"]) for s in end["state"].values()}
        assert steps == {int(next(iter(saved["state"].values()))["step"]) + 300}  # restored, then 600 steps / 2
