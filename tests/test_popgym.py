"""POPGym's RepeatFirstEasy on the real package, through the vector files: observations, rewards, what memory is worth,
the one-line missing-extra error, and a run that trains and resumes (a new episode: the deck is not captured)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from dqn_core.envs import family_for
from dqn_core.envs.classic import make_classic_env
from tests.helpers import CLASSIC_TINY, ROOT, needs, run_in_process

pytestmark = needs("popgym")

ENV = "popgym-RepeatFirstEasy-v0"


def play(env, policy, episodes: int, seed: int) -> list[tuple[float, int]]:
    """(return, length) of each episode under ``policy(first_obs, obs)``."""
    results = []
    obs, _ = env.reset(seed=seed)
    for _ in range(episodes):
        first, done = obs, False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(first, obs))
            done = terminated or truncated
        results.append((info["episode"]["r"], info["episode"]["l"]))
        obs, _ = env.reset()
    return results


def test_one_hot_suits_and_what_memory_is_worth():
    env = make_classic_env(ENV, seed=0)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4,) and obs.dtype == np.float32 and obs.sum() == 1.0 and env.action_space.n == 4
    assert family_for(ENV, pixels=False).name == "popgym"
    remembered = play(env, lambda first, obs: int(first.argmax()), episodes=5, seed=1)
    assert all(length == 51 and abs(ret - 1.0) < 1e-9 for ret, length in remembered)  # +1/51 on each of 51 steps
    constant = play(env, lambda first, obs: 0, episodes=200, seed=2)
    assert abs(np.mean([ret for ret, _ in constant]) + 0.5) < 0.1  # right a quarter of the time: 1/4 - 3/4
    current = play(env, lambda first, obs: int(obs.argmax()), episodes=200, seed=3)  # what a frame stack can do
    assert abs(np.mean([ret for ret, _ in current]) + 0.5) < 0.1


def test_a_missing_popgym_is_one_line():
    code = ("import sys; sys.modules['popgym'] = None\n"  # import popgym now raises ImportError
            "from dqn_core.envs.classic import make_classic_env\n"
            f"make_classic_env({ENV!r})")
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert 'POPGym is not installed; install it with: pip install -e ".[popgym]"' in result.stderr


@pytest.mark.slow
@pytest.mark.parametrize("algo, flags", [("dqn_cartpole", []), ("dqn_cartpole", ["--frame-stack", "4"]),
                                         ("drqn_cartpole", ["--lstm-size", "8", "--hidden", "16"])],
                         ids=["dqn", "dqn-stack-4", "drqn"])
def test_the_vector_files_train_and_resume_with_a_new_episode(tmp_path, capsys, algo, flags):
    run_in_process(f"algos/{algo}.py", "--env-id", ENV, *CLASSIC_TINY, *flags, "--save-buffer", "--output-dir",
                   str(tmp_path), "--run-name", "a")
    capsys.readouterr()
    checkpoint = tmp_path / "a" / "checkpoints" / f"{algo}_300_steps.pt"
    run_in_process(f"algos/{algo}.py", "--resume", str(checkpoint), "--output-dir", str(tmp_path),
                   "--run-name", "b")
    out = capsys.readouterr().out
    assert "this env cannot be restored, a new episode starts" in out
    assert (tmp_path / "b" / "final_model.pt").is_file()
    # the scripts rebuild the env the model was trained on, frame stack included
    run_in_process("scripts/q_values.py", "--model", str(tmp_path / "b" / "final_model.pt"),
                   "--output", str(tmp_path / "q.png"), "--max-steps", "10")
    assert (tmp_path / "q.png").is_file()
