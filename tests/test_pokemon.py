"""Pokemon Red on PyBoy, end to end on the real emulator, with a ROM assembled by the tests (no commercial ROM).

tests/gameboy_rom.py builds it: a player on 20 x 18 tile maps at Pokemon Red's RAM addresses, a door
on the right edge to the next map, an event flag on map 1 and a badge on map 2.
"""

from __future__ import annotations

import builtins
import csv

import imageio.v2 as imageio
import numpy as np
import pytest

from dqn_core.checkpoint import load_checkpoint, save_checkpoint
from dqn_core.env_state import env_state, restorable, restore_env_state
from dqn_core.envs.pokemon import BUTTONS, RED_SHA1, check_rom, exploration_map, make_pokemon_env
from dqn_core.errors import UsageError
from tests.gameboy_rom import START_X, START_Y, WIDTH, build_test_rom, rom_with, write_test_game
from tests.helpers import needs, run, run_in_process

pytestmark = [pytest.mark.slow, needs("pokemon")]

FAST = {"hold_frames": 2, "action_frames": 4}  # the test ROM moves on a new press: a short step is enough
DOWN, LEFT, RIGHT, UP, A, B = range(6)


@pytest.fixture(scope="module")
def game(tmp_path_factory):
    """The test ROM and a save state past its boot screen."""
    return write_test_game(tmp_path_factory.mktemp("game"))


def make(game, **kwargs):
    rom, state = game
    return make_pokemon_env(str(rom), str(state), seed=0, **{**FAST, "start_jitter": 0, **kwargs})


def press(env, *actions):
    return [env.step(a) for a in actions]


# -- the ROM checks -------------------------------------------------------------------------------------------

def test_rom_checks_are_one_line_each(tmp_path, monkeypatch):
    with pytest.raises(UsageError, match="--rom is required"):
        check_rom(None)
    with pytest.raises(UsageError, match="no such file"):
        check_rom(str(tmp_path / "missing.gb"))
    bad = tmp_path / "bad.gb"
    bad.write_bytes(rom_with(checksum_ok=False))
    with pytest.raises(UsageError, match="not a Game Boy ROM .its header checksum is wrong"):
        check_rom(str(bad))
    other = tmp_path / "tetris.gb"
    other.write_bytes(rom_with(title="TETRIS"))
    import hashlib

    with pytest.raises(UsageError) as err:
        check_rom(str(other))
    message = str(err.value)
    assert "'TETRIS', not 'POKEMON RED'" in message and hashlib.sha1(other.read_bytes()).hexdigest() in message
    assert RED_SHA1 in message and "\n" not in message
    good = tmp_path / "red.gb"
    good.write_bytes(build_test_rom())
    assert check_rom(str(good)) == build_test_rom()

    def unreadable(self):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(type(good), "read_bytes", unreadable)
    with pytest.raises(UsageError, match="cannot be read .Permission denied"):
        check_rom(str(good))


def test_missing_pyboy_is_one_line_naming_the_extra(game, monkeypatch):
    real_import = builtins.__import__

    def no_pyboy(name, *args, **kwargs):
        if name == "pyboy" or name.startswith("pyboy."):
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pyboy)
    with pytest.raises(UsageError, match=r'pip install -e "\.\[pyboy\]"'):
        make(game)


@pytest.mark.parametrize("script", ["algos/dqn_pokemon_red.py", "algos/dqn_pokemon_red_pyboy.py"])
def test_the_training_file_and_its_alias_refuse_a_missing_rom_in_one_line(tmp_path, script):
    done = run(script, "--output-dir", str(tmp_path))
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "error: --rom is required: the path to your own Pokemon Red ROM (.gb); dqn ships none"]


def test_a_bad_save_state_is_one_line(game, tmp_path):
    junk = tmp_path / "junk.state"
    junk.write_bytes(b"not a state" * 10)
    with pytest.raises(UsageError, match="is not a PyBoy save state"):
        make_pokemon_env(str(game[0]), str(junk))
    with pytest.raises(UsageError, match="cannot be read"):
        make_pokemon_env(str(game[0]), str(tmp_path / "missing.state"))


# -- the env on the emulator ------------------------------------------------------------------------------------

def test_spaces_buttons_and_the_save_state_start(game):
    env = make(game)
    obs, info = env.reset(seed=0)
    assert env.action_space.n == len(BUTTONS) == 6 and obs.shape == (4, 84, 84) and obs.dtype == np.uint8
    assert info["position"] == (0, START_X, START_Y)
    assert make(game, start_button=True).action_space.n == 7
    # the sprite marks the player's tile: moving it changes the screen
    moved = press(env, RIGHT, RIGHT)[-1][0]
    assert moved[-1].tobytes() != obs[-1].tobytes()
    assert env.unwrapped.position() == (0, START_X + 2, START_Y)
    # every reset goes back to the save state
    assert env.reset()[1]["position"] == (0, START_X, START_Y)
    env.close()


def test_rewards_new_tiles_maps_events_badges(game):
    env = make(game, max_steps=100)
    env.reset(seed=0)
    steps = press(env, RIGHT, LEFT, LEFT)
    assert [s[1] for s in steps] == [1.0, 0.0, 1.0]  # new tile, old tile, new tile
    # walk right through two doors: map 1 sets the event flag, map 2 the badge
    rewards, positions = [], []
    for _ in range(2 * WIDTH + 2):
        _, reward, terminated, truncated, info = env.step(RIGHT)
        rewards.append(reward)
        positions.append(info["position"])
        assert not terminated and not truncated
    door_1 = positions.index((1, 0, START_Y))
    assert rewards[door_1] == 1.0 + 5.0 + 2.0  # new tile + new map + one event flag
    door_2 = positions.index((2, 0, START_Y))
    assert rewards[door_2] == 1.0 + 5.0 + 20.0  # new tile + new map + a badge
    base = env.unwrapped
    assert base.events() == 1 and base.badges() == 1 and len(base.maps) == 3
    env.close()


def test_loop_and_stuck_penalties_and_the_episode_extras(game):
    env = make(game, max_steps=12, revisit_limit=2, stuck_steps=3, penalty_revisit=0.5, penalty_stuck=0.25)
    env.reset(seed=0)
    # back and forth: the start tile's 3rd visit (the reset counts as one) is a loop
    rewards = [s[1] for s in press(env, RIGHT, LEFT, RIGHT, LEFT)]
    assert rewards == [1.0, 0.0, 0.0, -0.5]
    # A does nothing on this ROM: the position stays, and from the 3rd unchanged step on it is stuck
    rewards = [s[1] for s in press(env, A, A, A, A)]
    assert rewards == [-0.5, -0.5, -0.5 - 0.25, -0.5 - 0.25]
    steps = press(env, UP, UP, UP, UP)
    *_, (_, _, terminated, truncated, info) = steps
    assert truncated and not terminated  # the step limit truncates; the game never terminates
    episode = info["episode"]
    assert episode["l"] == 12 and episode["unique_positions"] == 4  # start, right of it, two tiles up
    assert episode["maps_visited"] == 1 and episode["stuck_steps"] == 2 and episode["events"] == 0
    assert episode["reward_stuck"] == -0.5 and episode["reward_position"] == 3.0
    assert episode["r"] == pytest.approx(sum(episode[f"reward_{t}"] for t in
                                             ("position", "map", "event", "badge", "revisit", "stuck")))
    env.close()


def test_capture_and_restore_is_exact(game):
    env = make(game, max_steps=500)
    assert restorable(env)
    env.reset(seed=0)
    press(env, *[RIGHT] * 25, DOWN, DOWN)
    state = env_state(env)
    first = [(s[0].tobytes(), s[1], s[4]["position"]) for s in press(env, *[RIGHT, UP, LEFT, A] * 5)]
    counters = (dict(env.unwrapped.visits), set(env.unwrapped.maps), dict(env.unwrapped.term_sums))
    restore_env_state(env, state)
    again = [(s[0].tobytes(), s[1], s[4]["position"]) for s in press(env, *[RIGHT, UP, LEFT, A] * 5)]
    assert again == first
    assert (dict(env.unwrapped.visits), set(env.unwrapped.maps), dict(env.unwrapped.term_sums)) == counters
    env.close()


def test_exploration_map_draws_each_visited_map():
    coverage = {0: np.zeros((256, 256), dtype=np.int64), 3: np.zeros((256, 256), dtype=np.int64)}
    coverage[0][2, 2:6] = [1, 2, 3, 50]
    coverage[3][5:8, 0] = 1
    image = exploration_map(coverage, tile=8)
    assert image.dtype == np.uint8 and image.shape[2] == 3
    assert image.shape[0] >= 14 + 3 * 8  # the label over the taller panel (3 tiles)
    assert exploration_map({}).shape == (14, 60, 3)


# -- the training file ----------------------------------------------------------------------------------------

TINY = ["--total-timesteps", "240", "--learning-starts", "80", "--buffer-size", "300", "--batch-size", "8",
        "--target-network-frequency", "50", "--eval-freq", "120", "--eval-episodes", "1", "--max-episode-steps", "50",
        "--checkpoint-freq", "120", "--hold-frames", "2", "--action-frames", "4", "--device", "cpu"]


@pytest.mark.parametrize("with_buffer", [True, False], ids=["saved-buffer", "no-buffer"])
def test_train_then_resume_exactly_with_the_emulator_state(game, tmp_path, capsys, with_buffer):
    rom, state = game
    run_in_process("algos/dqn_pokemon_red.py", "--rom", str(rom), "--state", str(state), *TINY, "--save-buffer",
                   "--output-dir", str(tmp_path), "--run-name", "a")
    run_dir = tmp_path / "a"
    for path in ("final_model.pt", "eval.csv", "eval_extras.csv", "exploration/eval_120.png",
                 "exploration/train_240.png", "checkpoints/dqn_pokemon_red_120_steps.pt"):
        assert (run_dir / path).is_file(), path
    with (run_dir / "eval_extras.csv").open() as f:
        extras = list(csv.DictReader(f))
    assert [int(r["step"]) for r in extras] == [120, 240] and float(extras[0]["unique_positions"]) >= 1
    checkpoint = run_dir / "checkpoints" / "dqn_pokemon_red_120_steps.pt"
    saved = load_checkpoint(checkpoint)
    assert saved["parts"]["env"] is not None  # the emulator is in the checkpoint
    if not with_buffer:
        saved["parts"]["buffer"] = None
        checkpoint = tmp_path / "no_buffer.pt"
        save_checkpoint(checkpoint, saved)
    capsys.readouterr()
    run_in_process("algos/dqn_pokemon_red.py", "--resume", str(checkpoint), "--output-dir", str(tmp_path),
                   "--run-name", "b")
    out = capsys.readouterr().out
    resumed = load_checkpoint(tmp_path / "b" / "final_model.pt")
    uninterrupted = load_checkpoint(run_dir / "final_model.pt")
    if with_buffer:  # bit for bit the run that was never interrupted
        assert "env restored mid-episode" in out
        assert all((resumed["q_network"][k] == uninterrupted["q_network"][k]).all() for k in resumed["q_network"])
        assert (tmp_path / "b" / "eval.csv").read_text() == (run_dir / "eval.csv").read_text()
        assert (tmp_path / "b" / "eval_extras.csv").read_text() == (run_dir / "eval_extras.csv").read_text()
        # the model plays its own ROM from its own save state into a GIF
        run_in_process("scripts/render.py", "--model", str(tmp_path / "b" / "final_model.pt"),
                       "--output", str(tmp_path / "red.gif"), "--max-steps", "20")
        frames = imageio.mimread(tmp_path / "red.gif")
        assert len(frames) >= 2 and frames[0].shape[0] * 160 == frames[0].shape[1] * 144  # the 160x144 screen
    else:
        assert "at step 120: the checkpoint holds no replay buffer" in out


def unique_positions_of_random_play(game, steps: int, episodes: int) -> float:
    env = make(game, max_steps=steps)
    rng = np.random.default_rng(0)
    counts = []
    for episode in range(episodes):
        env.reset(seed=episode)
        for _ in range(steps):
            *_, info = env.step(int(rng.integers(env.action_space.n)))
        counts.append(info["episode"]["unique_positions"])
    env.close()
    return float(np.mean(counts))


def test_a_short_dqn_run_explores_clearly_more_than_random_play(game, tmp_path):
    """A learning check: after 1,000 steps the greedy agent covers far more tiles than random buttons do."""
    rom, state = game
    run_in_process("algos/dqn_pokemon_red.py", "--rom", str(rom), "--state", str(state), "--hold-frames", "2",
                   "--action-frames", "4", "--max-episode-steps", "100", "--total-timesteps", "1000",
                   "--learning-starts", "300", "--buffer-size", "2000", "--exploration-fraction", "0.5",
                   "--target-network-frequency", "200", "--train-frequency", "2", "--eval-freq", "0",
                   "--eval-episodes", "2", "--seed", "1", "--device", "cpu", "--output-dir", str(tmp_path))
    with (tmp_path / "dqn_pokemon_red" / "eval_extras.csv").open() as f:
        trained = float(list(csv.DictReader(f))[-1]["unique_positions"])
    random_play = unique_positions_of_random_play(game, steps=100, episodes=5)
    print(f"unique positions in 100 steps: trained {trained:.1f}, random play {random_play:.1f}")
    assert trained >= 1.5 * random_play, (trained, random_play)
