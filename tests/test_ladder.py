"""The task ladder: GridWorld and its exact solution, tabular Q-learning, one-hot observations, the task probe,
the Q-value plot."""

from __future__ import annotations

import gymnasium as gym
import imageio.v2 as imageio
import numpy as np
import pytest
import torch
from gymnasium import spaces

import tests.fake_envs  # noqa: F401  (registers the CompositeToy ids)
from dqn_core.checkpoint import load_checkpoint, save_checkpoint
from dqn_core.envs.classic import check_vector_obs, make_classic_env
from dqn_core.envs.gridworld import DEFAULT_GRID, GridWorld, greedy_path, parse, value_iteration
from dqn_core.errors import UsageError
from tests.helpers import needs, run_in_process

COMPOSITE = "tests.fake_envs:CompositeToy"
SMALL = "S.#\n..G"
TRAPPED = "S.T\n...\n..G"


def test_gridworld_moves_walls_traps_goal_and_time_limit():
    env = GridWorld(TRAPPED, obs="coords", step_cost=0.1, max_steps=3)
    obs, _ = env.reset(seed=0)
    assert obs.tolist() == [0.0, 0.0]
    assert env.step(0)[1:4] == (-0.1, False, False)  # up, off the map: stays, pays the step
    assert env.position == (0, 0)
    assert env.step(1)[1:4] == (-0.1, False, False)  # right
    assert env.step(1)[1:4] == (-1.0, True, False)  # into the trap: the end, with its penalty
    env.reset()
    for action in (2, 2, 1):  # down, down, right: the third step hits the time limit
        _, reward, terminated, truncated, _ = env.step(action)
    assert (terminated, truncated) == (False, True)
    env = GridWorld(SMALL, obs="index")
    env.reset()
    assert env.step(1)[0] == 1 and env.step(1)[0] == 1  # right, then into the wall: stays at cell 1
    assert env.step(2)[0] == 4 and env.step(1)[1:3] == (1.0, True)  # down, right: the goal


def test_gridworld_observations_and_render():
    assert GridWorld(obs="index").observation_space.n == 7 * 8
    image, _ = GridWorld(obs="image").reset()
    assert image.shape == (84, 84) and image.dtype == np.uint8
    assert image[42, 42] == 192 and image[0, 0] == 64  # the agent at the centre; outside the map is wall
    frame = GridWorld(render_mode="rgb_array")
    frame.reset()
    assert frame.render().shape == (7 * 16, 8 * 16, 3)
    with pytest.raises(ValueError, match="exactly one S"):
        parse("..G")
    with pytest.raises(ValueError, match="unknown map characters"):
        parse("S.X\n..G")


def test_value_iteration_by_hand():
    values, policy = value_iteration(SMALL, gamma=0.9, step_cost=0.01)
    # S -> 3 steps to G at best: -0.01, -0.01, +1, discounted
    assert values[0, 0] == pytest.approx(-0.01 - 0.9 * 0.01 + 0.81 * 1.0)
    assert len(greedy_path(SMALL, policy)) - 1 == 3
    _, policy = value_iteration(TRAPPED)
    path = greedy_path(TRAPPED, policy)
    assert len(path) - 1 == 4 and (0, 2) not in path  # around the trap, never through it
    _, policy = value_iteration(DEFAULT_GRID)
    assert len(greedy_path(DEFAULT_GRID, policy)) - 1 == 17


def test_q_learning_finds_the_optimal_path(tmp_path, capsys):
    (tmp_path / "map.txt").write_text(TRAPPED)
    with pytest.raises(SystemExit) as done:
        run_in_process("algos/q_learning_gridworld.py", "--map-file", str(tmp_path / "map.txt"),
                       "--total-timesteps", "3000", "--seed", "1")
    out = capsys.readouterr().out
    assert done.value.code == 0, out
    assert "optimal path (value iteration): 4 steps" in out and "greedy path of the Q-table:     4 steps" in out
    with pytest.raises(SystemExit) as done:  # the default map in its default budget
        run_in_process("algos/q_learning_gridworld.py")
    assert done.value.code == 0 and "greedy path of the Q-table:     17 steps" in capsys.readouterr().out


def test_discrete_observations_are_one_hot():
    env = make_classic_env("FrozenLake-v1")
    assert env.observation_space.shape == (16,) and env.observation_space.dtype == np.float32
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.sum() == 1.0 and obs[0] == 1.0
    grid = make_classic_env("dqn/GridWorld-v0")
    assert grid.observation_space.shape == (56,)
    assert make_classic_env("dqn/FrozenLakeNotSlippery-v1").unwrapped.spec.kwargs["is_slippery"] is False


@pytest.mark.parametrize("env_id", [f"{COMPOSITE}Dict-v0", f"{COMPOSITE}Tuple-v0", "FrozenLake-v1", "CartPole-v1"])
def test_every_observation_is_gymnasiums_own_flattening_value_for_value(env_id):
    env = make_classic_env(env_id, seed=0)
    raw = env.unwrapped.observation_space
    obs, _ = env.reset(seed=3)
    for _ in range(40):
        inner = env.unwrapped._obs() if hasattr(env.unwrapped, "_obs") else None
        if inner is not None:  # the base env's own observation, flattened by gymnasium, is what the MLP sees
            np.testing.assert_array_equal(obs, spaces.flatten(raw, inner).astype(np.float32))
        assert obs.dtype == np.float32 and obs.shape == (spaces.flatdim(raw),) and env.observation_space.contains(obs)
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()


@pytest.mark.parametrize("env_id, k", [("CartPole-v1", 3), ("FrozenLake-v1", 2), ("Acrobot-v1", 1)])
def test_a_frame_stack_is_the_last_k_observations_flattened_oldest_first(env_id, k):
    """Against the same env unstacked, over random episodes: at reset k copies of the first observation, then a
    window sliding one observation a step; rewards and episode ends unchanged."""
    stacked, plain = make_classic_env(env_id, seed=3, frame_stack=k), make_classic_env(env_id, seed=3)
    dim = plain.observation_space.shape[0]
    assert stacked.observation_space.shape == (k * dim,)
    assert stacked.observation_space.contains(stacked.reset(seed=3)[0])
    rng = np.random.default_rng(0)
    for episode in range(3):
        obs, _ = stacked.reset(seed=episode)
        history = [plain.reset(seed=episode)[0]] * k
        assert np.array_equal(obs, np.concatenate(history))
        for _ in range(60):
            action = int(rng.integers(plain.action_space.n))
            obs, reward, terminated, truncated, _ = stacked.step(action)
            expected = plain.step(action)
            history = [*history[1:], expected[0]]
            assert np.array_equal(obs, np.concatenate(history)) and (reward, terminated, truncated) == expected[1:4]
            if terminated or truncated:
                break



@pytest.mark.parametrize("space", [spaces.Text(5), spaces.Sequence(spaces.Discrete(2)),
                                   spaces.Graph(spaces.Box(0, 1, (2,)), None)], ids=["text", "sequence", "graph"])
def test_an_observation_gymnasium_cannot_flatten_is_one_line_naming_it(space):
    env = gym.make("CartPole-v1")
    env.observation_space = space
    with pytest.raises(UsageError) as refused:
        check_vector_obs(env, "X-v0")
    line = str(refused.value)
    assert "\n" not in line and line.startswith("the MLP Q-network needs an observation gymnasium can flatten")
    assert line.endswith(f"X-v0 has {space}")


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["Dict", "Tuple"])
def test_a_composite_observation_trains_resumes_both_ways_and_renders(tmp_path, kind):
    env_id = f"{COMPOSITE}{kind}-v0"
    tiny = ["--total-timesteps", "600", "--learning-starts", "100", "--buffer-size", "500", "--batch-size", "32",
            "--eval-freq", "300", "--eval-episodes", "2", "--checkpoint-freq", "300", "--torch-deterministic"]
    run_in_process("algos/dqn_cartpole.py", "--env-id", env_id, *tiny, "--save-buffer",
                   "--output-dir", str(tmp_path), "--run-name", "a")
    half = tmp_path / "a" / "checkpoints" / "dqn_cartpole_300_steps.pt"
    run_in_process("algos/dqn_cartpole.py", "--resume", str(half), "--run-name", "b")
    final = load_checkpoint(tmp_path / "a" / "final_model.pt")["q_network"]
    resumed = load_checkpoint(tmp_path / "b" / "final_model.pt")["q_network"]
    assert all(torch.equal(final[k], resumed[k]) for k in final)  # with the buffer: exactly the same run
    saved = load_checkpoint(half)
    saved["parts"]["buffer"] = None
    save_checkpoint(tmp_path / "no_buffer.pt", saved)
    run_in_process("algos/dqn_cartpole.py", "--resume", str(tmp_path / "no_buffer.pt"), "--run-name", "c")
    assert (tmp_path / "c" / "final_model.pt").is_file()
    gif = tmp_path / "toy.gif"
    run_in_process("scripts/render.py", "--model", str(tmp_path / "a" / "final_model.pt"), "--output", str(gif),
                   "--max-steps", "10", "--scale", "1")
    assert imageio.mimread(gif)[0].shape[:2] == (8, 40)  # the env's own RGB strip


@pytest.mark.parametrize(("env_id", "lines"), [
    (f"{COMPOSITE}Dict-v0", ["[  ok] observation sufficient: Dict of parts that the vector file flattens into 9",
                             f"start from    python algos/dqn_cartpole.py --env-id {COMPOSITE}Dict-v0"]),
    ("CartPole-v1", ["[  ok] discrete actions", "start from    python algos/dqn_cartpole.py --env-id CartPole-v1"]),
    ("MountainCar-v0", ["[  no] rewards within reasonable time: the reward is always -1 and no episode terminates",
                        "n-step returns"]),
    ("Pendulum-v1", ["[  no] discrete actions", "not a DQN task as it stands"]),
    ("FrozenLake-v1", ["a cell index of 16", "algos/dqn_cartpole.py --env-id FrozenLake-v1"]),
    ("Acrobot-v1", ["usual value -1; mean -1, range [-1, -1]", "episodes      6 finished, length 500.0"]),
])
def test_check_task_verdicts(capsys, env_id, lines):
    run_in_process("scripts/check_task.py", "--env-id", env_id, "--steps", "3000")
    out = capsys.readouterr().out
    for line in lines:
        assert line in out, out


@needs("matplotlib")
def test_q_values_plot_and_csv(tmp_path, capsys):
    run_in_process("algos/dqn_cartpole.py", "--total-timesteps", "600", "--learning-starts", "200",
                   "--batch-size", "32", "--eval-freq", "0", "--eval-episodes", "1", "--output-dir", str(tmp_path),
                   "--run-name", "r")
    run_in_process("scripts/q_values.py", "--model", str(tmp_path / "r" / "final_model.pt"),
                   "--output", str(tmp_path / "q.png"))
    assert (tmp_path / "q.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = (tmp_path / "q.csv").read_text().splitlines()
    assert rows[0] == "step,action,reward,q_push_left,q_push_right" and len(rows) > 5
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize(("script", "env_id"), [
    pytest.param("algos/dqn_cartpole.py", "LunarLander-v3", marks=needs("Box2D")),  # Box2D, from the dev extra
    ("algos/double_dqn_cartpole.py", "MountainCar-v0"),
    ("algos/dueling_dqn_cartpole.py", "dqn/FrozenLakeNotSlippery-v1"),  # one-hot, unchanged file
    ("algos/dqn_atari.py", "dqn/GridWorldImage-v0"),  # the CNN and the frame buffer on a non-Atari image env
])
@pytest.mark.slow
def test_ladder_tasks_train_with_the_existing_files(tmp_path, capsys, script, env_id):
    run_in_process(script, "--env-id", env_id, "--total-timesteps", "400", "--learning-starts", "100",
                   "--batch-size", "32", "--buffer-size", "400", "--eval-freq", "200", "--eval-episodes", "1",
                   "--output-dir", str(tmp_path), "--run-name", "r")
    assert "eval over 1 episodes" in capsys.readouterr().out
    rows = (tmp_path / "r" / "eval.csv").read_text().splitlines()
    assert len(rows) == 3  # header, step 200, step 400



def test_dead_units_finds_a_layer_that_never_fires(tmp_path, capsys):
    import torch

    run_in_process("algos/dqn_cartpole.py", "--total-timesteps", "600", "--learning-starts", "200",
                   "--batch-size", "32", "--eval-freq", "0", "--eval-episodes", "1", "--output-dir", str(tmp_path),
                   "--run-name", "r")
    model = torch.load(tmp_path / "r" / "final_model.pt", weights_only=True)
    model["q_network"]["torso.2.bias"].fill_(-1e3)  # the second hidden layer: negative for every input
    torch.save(model, tmp_path / "dead.pt")
    for name, expect_dead in (("final_model.pt", False), ("../dead.pt", True)):
        run_in_process("scripts/dead_units.py", "--model", str(tmp_path / "r" / name), "--steps", "200")
        out = capsys.readouterr().out
        rows = {line.split(" | ")[0][2:]: line for line in out.splitlines() if line.startswith("| torso")}
        assert set(rows) == {"torso.1", "torso.3"}, out
        assert ("| 0 of 84 | 0.0000 |" in rows["torso.3"]) == expect_dead, out
        assert "| 0 of 120 |" not in rows["torso.1"], out
