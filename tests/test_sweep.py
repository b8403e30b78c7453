"""scripts/sweep.py on a local Ray: a 2 x 2 grid that finishes and reports, failures, bad grids, kill and resume."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from tests.helpers import ROOT, needs, run

pytestmark = [pytest.mark.slow, needs("ray")]

TINY = ["--total-timesteps", "600", "--learning-starts", "200", "--buffer-size", "500", "--batch-size", "32",
        "--eval-freq", "300", "--eval-episodes", "2", "--checkpoint-freq", "300"]


def sweep(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return run("scripts/sweep.py", *args, timeout=timeout)


def test_a_grid_runs_every_combination_and_reports_failures(tmp_path):
    done = sweep("algos/dqn_cartpole.py", "--seed", "1", "2", "--learning-rate", "1e-3", "-1", *TINY,
                 "--output-dir", str(tmp_path), "--name", "g")
    assert done.returncode == 1, done.stdout[-3000:] + done.stderr[-3000:]  # 1: some trial failed
    folder = tmp_path / "g"
    trials = json.loads((folder / "sweep.json").read_text())["trials"]
    assert sorted(t["trial"] for t in trials) == ["seed=1__learning-rate=-1", "seed=1__learning-rate=1e-3",
                                                  "seed=2__learning-rate=-1", "seed=2__learning-rate=1e-3"]
    for seed in (1, 2):  # the good trials ran the file unchanged into the usual run layout
        run_dir = folder / "runs" / f"seed={seed}__learning-rate=1e-3"
        assert (run_dir / "final_model.pt").is_file()
        assert [line.split(",")[0] for line in (run_dir / "eval.csv").read_text().splitlines()] == \
            ["step", "300", "600"]
        assert f"| seed={seed}__learning-rate=1e-3 | done | 600 |" in done.stdout
    # the bad ones failed with their own error line, and did not stop the others
    assert "| seed=1__learning-rate=-1 | failed: seed=1__learning-rate=-1 exited with code 2: error: " \
           "--learning-rate must be > 0, got -1.0 |" in done.stdout
    # the sweep folder aggregates into one group of two seeds (the failed trials left no evaluation)
    table = run("scripts/aggregate.py", str(folder), "--output", str(tmp_path / "agg" / "t"), timeout=120)
    assert table.returncode == 0, table.stderr[-2000:]
    rows = (tmp_path / "agg" / "t.md").read_text().splitlines()
    assert len(rows) == 3 and rows[2].startswith("| CartPole-v1 | dqn_cartpole | 2 | 600 |")
    assert (tmp_path / "agg" / "t_CartPole-v1.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(("args", "line"), [
    (["--seed", "1", "2", "--learnin-rate", "1e-3"], "has no flag --learnin-rate; did you mean --learning-rate?"),
    (["--env-id", "CartPol-v1", "Acrobot-v1"], "unknown env id 'CartPol-v1'; did you mean CartPole-v1, "),
    (["--run-name", "x"], "--run-name is set by the sweep for each trial"),
    (["--variant", "base"], "--variant 'base': write NAME: FLAGS"),
    (["--variant", "a: --nope 1"], "has no flag --nope"),
])
def test_a_bad_grid_is_one_line_before_any_trial(tmp_path, args, line):
    done = sweep("algos/dqn_cartpole.py", *args, "--output-dir", str(tmp_path), "--name", "bad", timeout=60)
    assert done.returncode == 2 and done.stderr.strip() == f"error: {done.stderr.strip()[7:]}"
    assert line in done.stderr and done.stderr.strip().count("\n") == 0
    assert not (tmp_path / "bad").exists()


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_an_address_where_no_head_listens_is_one_line_within_seconds(tmp_path):
    address = f"127.0.0.1:{free_port()}"  # a typo in the port, as a user makes it
    started = time.time()
    done = sweep("algos/dqn_cartpole.py", *TINY, "--address", address, "--output-dir", str(tmp_path), "--name", "a",
                 timeout=120)
    assert done.returncode == 2 and done.stderr.strip().count("\n") == 0, done.stderr[-2000:]
    assert done.stderr.startswith(f"error: no Ray head answers at {address} (Connection refused)")
    assert time.time() - started < 30  # most of it is importing Ray; the probe itself takes milliseconds
    assert not (tmp_path / "a").exists()


@pytest.fixture
def ray_head():
    """A Ray head of our own, as a cluster user starts one (token authentication, this test's own token), on a free
    port of this machine, stopped whatever the test does. Ray advertises the machine's address even when told
    127.0.0.1, and its GCS listens on every interface; the sweep reaches it through 127.0.0.1."""
    ray = str(Path(sys.executable).parent / "ray")
    port = free_port()
    env = dict(os.environ, RAY_AUTH_TOKEN=secrets.token_hex(16))
    temp = tempfile.mkdtemp(prefix="ray-", dir="/tmp")  # Ray's socket paths must stay under 108 bytes
    # In a session of its own: its daemons keep that process group, so stopping the group stops this head and
    # nothing else (`ray stop` would stop every Ray on the machine, a user's running sweep included).
    start = subprocess.Popen([ray, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
                              "--num-cpus", "2", "--include-dashboard", "false", "--disable-usage-stats",
                              "--temp-dir", temp], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=env, start_new_session=True)
    try:
        out, err = start.communicate(timeout=180)
        assert start.returncode == 0, out[-2000:] + err[-2000:]
        yield f"127.0.0.1:{port}", env
    finally:
        stop_process_group(start.pid)
        shutil.rmtree(temp, ignore_errors=True)


def stop_process_group(group: int) -> None:
    """SIGTERM to every process of the group, then SIGKILL to whatever is left after 10 s."""
    for sig, wait in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 0.0)):
        try:
            os.killpg(group, sig)
        except ProcessLookupError:
            return
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline:
            try:
                os.killpg(group, 0)
            except ProcessLookupError:
                return
            time.sleep(0.2)


def token_authentication() -> bool:
    import ray._raylet

    return hasattr(ray._raylet, "AuthenticationTokenLoader")


def refuses_without_a_token(address: str, tmp_path: Path) -> None:
    no_token = run("scripts/sweep.py", "algos/dqn_cartpole.py", *TINY, "--address", address, "--output-dir",
                   str(tmp_path), "--name", "t", timeout=120,
                   env={"RAY_AUTH_TOKEN": "", "HOME": str(tmp_path)})  # no token anywhere, ~/.ray's included
    assert no_token.returncode == 2 and no_token.stderr.count("\n") == 1, no_token.stderr[-2000:]
    assert "has no token" in no_token.stderr and not (tmp_path / "t").exists()


def test_a_sweep_runs_on_a_cluster_head_given_by_address(tmp_path, ray_head):
    address, env = ray_head
    if token_authentication():  # Ray 2.5x's default; an older Ray joins a cluster without a token
        refuses_without_a_token(address, tmp_path)
    done = run("scripts/sweep.py", "algos/dqn_cartpole.py", "--seed", "1", "2", *TINY, "--address", address,
               "--output-dir", str(tmp_path), "--name", "c", timeout=300, env=env)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    for seed in (1, 2):
        assert f"| seed={seed} | done | 600 |" in done.stdout
        run_dir = tmp_path / "c" / "runs" / f"seed={seed}"
        assert [line.split(",")[0] for line in (run_dir / "eval.csv").read_text().splitlines()] == \
            ["step", "300", "600"]


def test_an_interrupted_sweep_resumes_each_trial_from_its_checkpoint(tmp_path):
    longer = ["--total-timesteps", "30000", "--learning-starts", "200", "--buffer-size", "500", "--batch-size", "32",
              "--eval-freq", "30000", "--eval-episodes", "2", "--checkpoint-freq", "500"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    process = subprocess.Popen([sys.executable, "scripts/sweep.py", "algos/dqn_cartpole.py", "--seed", "1", "2",
                                *longer, "--max-concurrent", "1", "--output-dir", str(tmp_path), "--name", "k"],
                               cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               start_new_session=True)
    checkpoints = tmp_path / "k" / "runs" / "seed=1" / "checkpoints"
    deadline = time.time() + 180
    while time.time() < deadline and len(list(checkpoints.glob("*_steps.pt"))) < 2:
        time.sleep(0.5)
    assert len(list(checkpoints.glob("*_steps.pt"))) >= 2, process.communicate(timeout=60)[0][-3000:]
    os.killpg(process.pid, signal.SIGINT)  # Ctrl-C on the sweep...
    # ...and its trial's training process dies at once, as in a crash (only it has the runs folder in its command)
    subprocess.run(["pkill", "-KILL", "-f", str(tmp_path / "k" / "runs")], check=False)
    process.communicate(timeout=120)
    assert not (tmp_path / "k" / "runs" / "seed=1" / "final_model.pt").exists()
    done = sweep("--resume", str(tmp_path / "k"), timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    log = (tmp_path / "k" / "logs" / "seed=1.log").read_text()
    assert "--resume" in log and "resumed from" in log  # continued from its checkpoint, not from scratch
    for seed in (1, 2):
        assert (tmp_path / "k" / "runs" / f"seed={seed}" / "final_model.pt").is_file()
        assert f"| seed={seed} | done | 30000 |" in done.stdout


def test_resume_needs_a_sweep_folder(tmp_path):
    done = sweep("--resume", str(tmp_path), timeout=60)
    assert done.returncode == 2 and "is not a sweep folder" in done.stderr


def test_sweep_folder_is_not_reused(tmp_path):
    (tmp_path / "s").mkdir()
    done = sweep("algos/dqn_cartpole.py", "--seed", "1", "--output-dir", str(tmp_path), "--name", "s", timeout=60)
    assert done.returncode == 2 and "already exists" in done.stderr
    assert Path(tmp_path / "s").is_dir()


def test_iqm_and_bootstrap_by_hand():
    import numpy as np

    from tests.helpers import ROOT as root

    sys.path.insert(0, str(root / "scripts"))
    from aggregate import bootstrap, iqm

    assert iqm(np.array([4.0, 1.0, 3.0, 2.0])) == 2.5  # the middle two of four
    assert iqm(np.array([1.0, 2.0, 3.0])) == 2.0  # three runs: nothing trimmed
    assert iqm(np.array([100.0, 1, 2, 3, 4, 5, 6, -100])) == 3.5  # the extremes do not count
    low, high = bootstrap(np.array([5.0, 5.0, 5.0]), np.mean, 200, np.random.default_rng(0))
    assert low == high == 5.0
    low, high = bootstrap(np.array([0.0, 10.0]), np.mean, 2000, np.random.default_rng(0))
    assert low == 0.0 and high == 10.0  # both resamples of one value appear


def test_a_groups_curve_keeps_the_steps_all_its_runs_share():
    import numpy as np

    from tests.helpers import ROOT as root

    sys.path.insert(0, str(root / "scripts"))
    from aggregate import shared_points

    members = [{"steps": np.array([10, 20, 30, 40]), "returns": np.array([1.0, 2.0, 3.0, 4.0])},  # every 10
               {"steps": np.array([20, 40]), "returns": np.array([5.0, 6.0])}]  # every 20
    steps, values = shared_points(members)
    assert steps.tolist() == [20, 40]
    assert values.tolist() == [[2.0, 4.0], [5.0, 6.0]]  # both runs, at their own values there


def test_aggregate_names_a_group_by_what_splits_its_file_on_any_env():
    """lr splits the runs on GameA, so it names them on GameB too, where only one lr ran; total_timesteps differs
    only from env to env and names nothing; a setting one config lacks (an older run) names nothing either."""
    from pathlib import Path

    from tests.helpers import ROOT as root

    sys.path.insert(0, str(root / "scripts"))
    from aggregate import group_runs

    def make(env_id, lr, steps, seed, **more):
        return {"folder": Path(f"/runs/{env_id}_{lr}_{seed}"), "config": {"exp_name": "dqn", "env_id": env_id,
                "learning_rate": lr, "total_timesteps": steps, "seed": seed, **more}}

    runs = [make("GameA", 1e-3, 100, 1, gamma=0.9), make("GameA", 1e-4, 100, 1, gamma=0.99),
            make("GameA", 1e-4, 100, 2), make("GameB", 1e-4, 200, 1, gamma=0.9), make("GameB", 1e-4, 200, 2, gamma=0.9)]
    groups = group_runs(runs)
    assert {label: len(members) for label, members in groups.items()} == {
        ("dqn learning_rate=0.001", "GameA"): 1, ("dqn learning_rate=0.0001", "GameA"): 2,
        ("dqn learning_rate=0.0001", "GameB"): 2}


def test_aggregate_reads_an_episode_extra_and_leaves_out_unfinished_runs(tmp_path):
    import json

    for seed, success, finished in ((1, 0.5, True), (2, 0.7, True), (3, 0.0, False)):
        folder = tmp_path / f"run{seed}"
        folder.mkdir()
        (folder / "config.json").write_text(json.dumps({"exp_name": "drqn_minigrid", "env_id": "MiniGrid-MemoryS7-v0",
                                                        "seed": seed}))
        (folder / "eval.csv").write_text("step,mean_return,std_return,mean_length,episodes\n100,0.3,0.1,5,10\n")
        (folder / "eval_extras.csv").write_text(f"step,success\n100,{success}\n")
        if finished:
            (folder / "final_model.pt").write_bytes(b"")
    done = run("scripts/aggregate.py", str(tmp_path), "--metric", "success", "--output", str(tmp_path / "agg" / "t"),
               timeout=120)
    assert done.returncode == 0, done.stderr
    assert "left out 1 unfinished run(s)" in done.stdout
    assert "| MiniGrid-MemoryS7-v0 | drqn_minigrid | 2 | 100 | 0.60 +- 0.10 |" in done.stdout
    missing = run("scripts/aggregate.py", str(tmp_path), "--metric", "crafter_score", "--output", str(tmp_path / "x"),
                  timeout=120)
    assert missing.returncode == 2 and "no finished run folders with crafter_score" in missing.stderr


def test_aggregate_at_a_step_scores_runs_there_finished_or_not(tmp_path):
    """--at-step 40: runs cut at 40 of 100 steps count, each scored by its evaluation at 40; one cut at 20 does not."""
    import json

    for seed, evals in ((1, "20,1.0\n40,3.0\n60,9.0\n"), (2, "20,2.0\n40,5.0\n"), (3, "20,7.0\n")):
        folder = tmp_path / f"run{seed}"
        folder.mkdir()
        (folder / "config.json").write_text(json.dumps({"exp_name": "dqn_atari", "env_id": "PongNoFrameskip-v4",
                                                        "seed": seed, "total_timesteps": 100}))
        (folder / "eval.csv").write_text("step,mean_return\n" + evals)
    done = run("scripts/aggregate.py", str(tmp_path), "--at-step", "40", "--output", str(tmp_path / "agg" / "t"),
               timeout=120)
    assert done.returncode == 0, done.stderr
    assert "left out 1 unfinished run(s) (no evaluation at step 40)" in done.stdout
    assert "| PongNoFrameskip-v4 | dqn_atari | 2 | 40 | 4.00 +- 1.00 |" in done.stdout
    unfinished = run("scripts/aggregate.py", str(tmp_path), "--output", str(tmp_path / "agg" / "u"), timeout=120)
    assert unfinished.returncode == 2 and "no finished run folders" in unfinished.stderr
    bad = run("scripts/aggregate.py", str(tmp_path), "--at-step", "0", timeout=120)
    assert bad.returncode == 2 and bad.stderr.strip().splitlines()[-1].endswith("--at-step must be >= 1, got 0")


def test_aggregate_averages_the_last_training_episodes_before_each_evaluation(tmp_path):
    import json

    from torch.utils.tensorboard import SummaryWriter

    for seed, returns in ((1, [1.0, 2.0, 3.0, 10.0]), (2, [5.0, 5.0, 7.0, 9.0])):
        folder = tmp_path / f"run{seed}"
        folder.mkdir()
        (folder / "config.json").write_text(json.dumps({"exp_name": "dqn_minatar", "env_id": "MinAtar/Breakout-v0",
                                                        "seed": seed}))
        (folder / "eval.csv").write_text("step,mean_return,std_return,mean_length,episodes\n"
                                         "100,0.0,0,5,10\n200,0.0,0,5,10\n")
        (folder / "final_model.pt").write_bytes(b"")
        writer = SummaryWriter(str(folder / "tb"))
        for step, value in zip((10, 60, 99, 150), returns, strict=True):  # episodes that ended at these steps
            writer.add_scalar("charts/episodic_return", value, step)
        writer.close()
    done = run("scripts/aggregate.py", str(tmp_path), "--metric", "train_return", "--window", "2", "--output",
               str(tmp_path / "agg" / "t"), timeout=120)
    assert done.returncode == 0, done.stderr
    # at step 200 the last two episodes: (3 + 10) / 2 and (7 + 9) / 2; their mean 7.25 and std 0.75
    assert "| MinAtar/Breakout-v0 | dqn_minatar | 2 | 200 | 7.25 +- 0.75 |" in done.stdout
    assert (tmp_path / "agg" / "t_MinAtar-Breakout-v0.png").is_file()
    per_run = (tmp_path / "agg" / "t_runs.csv").read_text().splitlines()
    assert per_run[0] == "group,env_id,seed,step,train_return,folder"
    assert per_run[1:] == ["dqn_minatar,MinAtar/Breakout-v0,1,200,6.5,run1",
                           "dqn_minatar,MinAtar/Breakout-v0,2,200,8.0,run2"]
    bad = run("scripts/aggregate.py", str(tmp_path), "--metric", "train_return", "--window", "0", timeout=120)
    assert bad.returncode == 2 and "--window must be >= 1" in bad.stderr


def test_named_variants_are_one_axis_of_the_grid(tmp_path):
    sys.path.insert(0, str(ROOT / "scripts"))
    from sweep import plan, split_flags

    own, flags, script = split_flags(["algos/dqn_cartpole.py", "--seed", "1", "2", "--loss", "mse", "--variant",
                                      "base:", "huber: --loss huber --max-grad-norm 10", "--output-dir", str(tmp_path)])
    _, _, configs = plan(own, flags, script)
    trials = {c["trial"]: dict(zip(c["argv"][::2], c["argv"][1::2], strict=True)) for c in configs}
    assert sorted(trials) == ["variant=base__seed=1", "variant=base__seed=2", "variant=huber__seed=1",
                              "variant=huber__seed=2"]
    assert trials["variant=base__seed=1"] == {"--seed": "1", "--loss": "mse"}
    assert trials["variant=huber__seed=2"] == {"--seed": "2", "--loss": "huber", "--max-grad-norm": "10"}


def test_aggregate_names_a_sweeps_groups_by_their_variant(tmp_path):
    import json

    for variant, seed, final in (("base", 1, 100.0), ("base", 2, 200.0), ("mse", 1, 50.0), ("mse", 2, 70.0)):
        folder = tmp_path / "runs" / f"variant={variant}__seed={seed}"
        folder.mkdir(parents=True)
        loss = "mse" if variant == "mse" else "huber"
        (folder / "config.json").write_text(json.dumps({"exp_name": "dqn_cartpole", "env_id": "CartPole-v1",
                                                        "seed": seed, "loss": loss}))
        (folder / "eval.csv").write_text(f"step,mean_return,std_return,mean_length,episodes\n500,{final},0,5,10\n")
        (folder / "final_model.pt").write_bytes(b"")
    done = run("scripts/aggregate.py", str(tmp_path), "--output", str(tmp_path / "agg" / "t"), timeout=120)
    assert done.returncode == 0, done.stderr
    assert "| CartPole-v1 | dqn_cartpole variant=base | 2 | 500 | 150.00 +- 50.00 |" in done.stdout
    assert "| CartPole-v1 | dqn_cartpole variant=mse | 2 | 500 | 60.00 +- 10.00 |" in done.stdout


def test_aggregate_does_not_split_a_group_on_a_setting_older_runs_lack(tmp_path):
    import json

    for seed, config in ((1, {"max_grad_norm": 0.0}), (2, {}), (3, {"max_grad_norm": 0.0})):
        folder = tmp_path / f"run{seed}"
        folder.mkdir()
        (folder / "config.json").write_text(json.dumps({"exp_name": "dqn_cartpole", "env_id": "LunarLander-v3",
                                                        "seed": seed, **config}))
        (folder / "eval.csv").write_text(f"step,mean_return,std_return,mean_length,episodes\n9,{seed},0,5,10\n")
        (folder / "final_model.pt").write_bytes(b"")
    done = run("scripts/aggregate.py", str(tmp_path), "--output", str(tmp_path / "agg" / "t"), timeout=120)
    assert done.returncode == 0, done.stderr
    assert "| LunarLander-v3 | dqn_cartpole | 3 | 9 | 2.00 +- 0.82 |" in done.stdout


def test_aggregate_writes_a_table_by_env_with_the_columns_in_order(tmp_path):
    import json

    for algo, env_id, seed, final in (("dqn_cartpole", "CartPole-v1", 1, 100.0),
                                      ("dqn_cartpole", "CartPole-v1", 2, 300.0),
                                      ("dqn_cartpole", "Acrobot-v1", 1, -80.0),
                                      ("double_dqn_cartpole", "CartPole-v1", 1, 500.0)):
        folder = tmp_path / f"{algo}_{env_id}_{seed}"
        folder.mkdir()
        (folder / "config.json").write_text(json.dumps({"exp_name": algo, "env_id": env_id, "seed": seed}))
        (folder / "eval.csv").write_text(f"step,mean_return,std_return,mean_length,episodes\n9,{final},0,5,10\n")
        (folder / "final_model.pt").write_bytes(b"")
    out = tmp_path / "agg" / "t"
    done = run("scripts/aggregate.py", str(tmp_path), "--output", str(out), "--columns", "dqn_cartpole",
               "double_dqn_cartpole", timeout=120)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "agg" / "t_by_env.md").read_text().splitlines() == [
        "| env | dqn_cartpole | double_dqn_cartpole |",
        "|---|---|---|",
        "| Acrobot-v1 | -80.00 +- 0.00 | - |",
        "| CartPole-v1 | 200.00 +- 100.00 | 500.00 +- 0.00 |",
    ]
    bad = run("scripts/aggregate.py", str(tmp_path), "--output", str(tmp_path / "bad" / "t"), "--columns", "dqn",
              timeout=120)
    assert bad.returncode == 2 and "--columns names groups that have no runs: dqn" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and not (tmp_path / "bad").exists()
