"""One run per folder: ``dqn_core.run.claim_run_dir`` lets one process at a time hold a run folder.

The claim in this process and in a forked child (fast), then two real training processes started at
the same moment with the same ``--output-dir`` and ``--run-name`` (slow: two imports of torch).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import dqn_core.run
from dqn_core.checkpoint import load_checkpoint
from dqn_core.errors import UsageError
from dqn_core.run import LOCK_NAME, claim_run_dir, make_run_dir, release_run_dir
from tests.helpers import CLASSIC_TINY, ROOT


def in_use(folder: Path, pid: int) -> str:
    return (f"{folder} is in use by process {pid} (its {LOCK_NAME}); choose another --run-name, or wait for that run "
            "to end")


def test_a_second_claim_fails_until_the_first_is_released(tmp_path):
    folder = tmp_path / "runs" / "r"
    claim_run_dir(folder)
    try:
        assert (folder / LOCK_NAME).read_text() == f"{os.getpid()}\n"
        with pytest.raises(UsageError) as refused:
            claim_run_dir(folder)
        assert str(refused.value) == in_use(folder, os.getpid())
        claim_run_dir(tmp_path / "runs" / "other")  # another folder is free
        release_run_dir(tmp_path / "runs" / "other")
    finally:
        release_run_dir(folder)
    assert not (folder / LOCK_NAME).exists()
    claim_run_dir(folder)
    release_run_dir(folder)
    release_run_dir(folder)  # a folder this process does not hold: nothing happens


def test_another_process_holds_the_folder_until_it_dies_and_its_lock_file_then_blocks_nothing(tmp_path):
    folder = tmp_path / "r"
    ready_r, ready_w = os.pipe()
    child = os.fork()
    if child == 0:  # the child claims the folder, says so, and waits to be killed
        try:
            os.close(ready_r)
            claim_run_dir(folder)
            os.write(ready_w, b"1")
            signal.pause()
        finally:
            os._exit(1)
    os.close(ready_w)  # a child that fails closes the last writer: the read below ends
    try:
        assert os.read(ready_r, 1) == b"1"
        with pytest.raises(UsageError) as refused:
            claim_run_dir(folder)
        assert str(refused.value) == in_use(folder, child)
    finally:
        os.kill(child, signal.SIGKILL)
        os.waitpid(child, 0)
        os.close(ready_r)
    assert (folder / LOCK_NAME).read_text() == f"{child}\n"  # kill -9 left the file, with a pid no longer alive
    claim_run_dir(folder)  # ... which does not block: the lock died with its process
    assert (folder / LOCK_NAME).read_text() == f"{os.getpid()}\n"
    release_run_dir(folder)


def test_a_lock_file_released_while_a_claim_opens_it_is_not_a_claim(tmp_path, monkeypatch):
    """The holder deletes and unlocks run.lock just after a second claim opened it: the second claim must
    not count the lock it then gets on the deleted file, but lock a fresh run.lock."""
    folder = tmp_path / "r"
    claim_run_dir(folder)
    real_flock, calls = dqn_core.run.fcntl.flock, []

    def flock_after_release(fd, operation):
        if not calls:
            release_run_dir(folder)  # the holder ends between the second claim's open and its lock
        calls.append(fd)
        return real_flock(fd, operation)

    monkeypatch.setattr(dqn_core.run.fcntl, "flock", flock_after_release)
    claim_run_dir(folder)
    monkeypatch.undo()
    assert len(calls) == 2  # it went round once more
    try:
        with pytest.raises(UsageError):  # the file at run.lock's path is really locked
            claim_run_dir(folder)
    finally:
        release_run_dir(folder)


@dataclasses.dataclass
class Args:
    output_dir: str
    run_name: str | None = None
    seed: int = 1


def test_make_run_dir_claims_the_folder_and_releases_it_when_its_check_refuses(tmp_path):
    def refuse(folder: Path) -> None:
        raise UsageError(f"{folder} refused")

    with pytest.raises(UsageError, match="refused"):
        make_run_dir(Args(str(tmp_path), "r"), "unused", refuse)
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == []  # no config.json, no run.lock
    args = Args(str(tmp_path))
    folder = make_run_dir(args, "default")
    try:
        assert folder == tmp_path / "default" and args.run_name == "default"
        assert json.loads((folder / "config.json").read_text()) == dataclasses.asdict(args)
        with pytest.raises(UsageError, match="is in use by process"):
            make_run_dir(Args(str(tmp_path), "default", seed=2), "unused")
        assert json.loads((folder / "config.json").read_text())["seed"] == 1
    finally:
        release_run_dir(folder)


@pytest.mark.slow
def test_two_runs_started_at_once_in_one_folder_one_runs_the_other_is_refused(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    folder = tmp_path / "runs" / "r"
    processes = {seed: subprocess.Popen([sys.executable, "algos/dqn_cartpole.py", *CLASSIC_TINY, "--seed", str(seed),
                                         "--output-dir", str(tmp_path / "runs"), "--run-name", "r"],
                                        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for seed in (1, 2)}
    results = {seed: (p, *p.communicate(timeout=240)) for seed, p in processes.items()}
    codes = sorted(p.returncode for p, _, _ in results.values())
    assert codes == [0, 2], {seed: err[-2000:] for seed, (_, _, err) in results.items()}
    winner = next(seed for seed, (p, _, _) in results.items() if p.returncode == 0)
    loser_process, loser_out, loser_err = results[3 - winner]
    # refused in one line: while the winner runs (its lock), or, if the winner was done before the loser got there
    # (the loser's imports took longer on a loaded machine), because the folder already holds a run
    holds = (f"{folder} already holds a run; choose another --run-name, or continue it with --resume "
             "<its latest checkpoint>")
    assert loser_err.splitlines() in (["error: " + in_use(folder, processes[winner].pid)], ["error: " + holds])
    assert "run folder" not in loser_out
    # the folder holds the winner's run only
    assert json.loads((folder / "config.json").read_text())["seed"] == winner
    with (folder / "eval.csv").open() as f:
        assert [int(row["step"]) for row in csv.DictReader(f)] == [300, 600]
    assert sorted(p.name for p in (folder / "checkpoints").iterdir()) == ["dqn_cartpole_300_steps.pt",
                                                                         "dqn_cartpole_600_steps.pt"]
    for path in [folder / "final_model.pt", *(folder / "checkpoints").iterdir()]:
        assert load_checkpoint(path)["args"]["seed"] == winner
    assert len(list((folder / "tb").iterdir())) == 1  # one event file
    assert not (folder / LOCK_NAME).exists()  # released at the end
