"""The env layer every family shares: gymnasium's own checker, spec round trips, one-line errors, no cross imports."""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import json
import pkgutil
import subprocess
import sys
import warnings
from importlib.metadata import metadata

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dqn_core
from dqn_core.env_state import env_state, restore_env_state
from dqn_core.envs import families, family_for
from dqn_core.envs.atari import make_atari_env
from dqn_core.envs.classic import make_classic_env
from dqn_core.envs.common import EpisodeStats, did_you_mean, gym_make, start_new_game, wrapper_chain
from dqn_core.envs.crafter import make_crafter_env
from dqn_core.envs.minatar import make_minatar_env
from dqn_core.envs.vizdoom import make_vizdoom_env
from dqn_core.errors import UsageError
from tests.helpers import ROOT, TOOLS, needs

BUILDERS = {  # every env the library builds
    "atari-v4": lambda: make_atari_env("PongNoFrameskip-v4"),
    "atari-v5": lambda: make_atari_env("ALE/Breakout-v5"),
    "atari-no-life-loss-no-clip": lambda: make_atari_env("BreakoutNoFrameskip-v4", episodic_life=False,
                                                         clip_reward=False, frame_stack=2),
    "classic": lambda: make_classic_env("CartPole-v1"),
    "one-hot": lambda: make_classic_env("FrozenLake-v1"),
    "gridworld": lambda: make_classic_env("dqn/GridWorld-v0"),
    "gridworld-image": lambda: make_atari_env("dqn/GridWorldImage-v0"),
    "vizdoom": lambda: make_vizdoom_env("VizdoomBasic-v1", actions=["ATTACK", "MOVE_LEFT+ATTACK"]),
    "crafter": lambda: make_crafter_env(0, length=50),
    "crafter-color": lambda: make_crafter_env(0, color=True, frame_stack=2, length=50),
    "minatar": lambda: make_minatar_env("MinAtar/Seaquest-v0", frame_stack=2, render_mode="rgb_array"),
    "popgym": lambda: make_classic_env("popgym-RepeatFirstEasy-v0"),
}
MARKS = {"classic": needs("pygame"), "one-hot": needs("pygame"), "vizdoom": needs("vizdoom"),  # check_env renders
         "crafter": [pytest.mark.slow, needs("crafter")],
         "crafter-color": [pytest.mark.slow, needs("crafter")], "minatar": needs("minatar"),
         "popgym": needs("popgym")}


@pytest.fixture(autouse=True)
def headless(monkeypatch):
    # check_env also opens each env's "human" render mode: no window, no sound card here
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("SDL_AUDIODRIVER", "dummy")


def layers(env: gym.Env) -> list[type]:
    return [type(layer) for layer in wrapper_chain(env)]


# check_env loads the game ~20 times (~0.1 s each): the variant with Atari's options off is checked in the slow tier
CHECKED_SLOW = {"atari-no-life-loss-no-clip"}


def check_env_marks(name: str) -> list[pytest.MarkDecorator]:
    marks = MARKS.get(name, [])
    return [*(marks if isinstance(marks, list) else [marks]), *([pytest.mark.slow] if name in CHECKED_SLOW else [])]


@pytest.mark.parametrize("name", [pytest.param(name, marks=check_env_marks(name)) for name in BUILDERS])
def test_gymnasium_check_env_passes(name):
    env = BUILDERS[name]()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)  # raises on any API violation, re-creates the env from its spec to check render modes
    # what remains is advice that does not apply here (a wrapped env; CartPole's infinite bounds)
    for warning in caught:
        text = str(warning.message)
        assert "different from the unwrapped version" in text or "infinity" in text, text


@pytest.mark.parametrize("name", [pytest.param(name, marks=MARKS.get(name, ())) for name in BUILDERS])
def test_spec_rebuilds_the_same_chain_and_vector_envs(name):
    env = BUILDERS[name]()
    again = gym.make(env.spec)
    assert layers(again) == layers(env)
    obs_a, _ = env.reset(seed=5)
    obs_b, _ = again.reset(seed=5)
    assert np.array_equal(obs_a, obs_b)
    for action in (0, 1, 1, 0):
        assert np.array_equal(env.step(action)[0], again.step(action)[0])
    vector = gym.make_vec(env.spec, num_envs=2, vectorization_mode="sync")
    obs, _ = vector.reset(seed=5)
    assert obs.shape == (2, *env.observation_space.shape)
    assert np.array_equal(obs[0], obs_a)
    vector.close()


FOREIGN = {  # a training file -> what loading it must not load: another family's module or engine
    "algos/dqn_cartpole.py": ["ale_py", "cv2", "dqn_core.envs.atari", "vizdoom", "dqn_core.envs.vizdoom"],
    "algos/dqn_vizdoom.py": ["ale_py", "dqn_core.envs.atari"],
}


def family_modules() -> list[str]:
    """The module of each family of the registry (``families()``), and each family's engine."""
    mine = [name for name, module in list(sys.modules.items())
            if any(getattr(module, "FAMILY", None) is family for family in families())]
    assert len(mine) == len(families())
    return sorted(mine + [family.engine for family in families() if family.engine])


@pytest.fixture(scope="module")
def loaded() -> dict[str, list[str]]:
    """What each training file of ``FOREIGN`` loads of its list, and what importing every module of dqn_core outside
    dqn_core/envs/ and every script loads of ``family_modules()``: one interpreter, a fork of it per probe
    (tests/import_probe.py), each from the harness's base modules."""
    harness = [m.name for m in pkgutil.walk_packages(dqn_core.__path__, "dqn_core.")
               if not m.name.startswith("dqn_core.envs.")]
    scripts = sorted(p.stem for p in (ROOT / "scripts").glob("*.py"))
    assert "dqn_core.run" in harness and "list_envs" in scripts
    probes = {"harness": [harness + scripts, family_modules()],
              **{script: [[script], foreign] for script, foreign in FOREIGN.items()}}
    result = subprocess.run([sys.executable, "-m", "tests.import_probe", json.dumps(list(probes.values()))], cwd=ROOT,
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    return dict(zip(probes, json.loads(result.stdout.splitlines()[-1]), strict=True))


@pytest.mark.parametrize("script", list(FOREIGN))
def test_a_family_never_loads_another_familys_stack(loaded, script):
    assert loaded[script] == [], loaded[script]


def test_the_harness_and_the_scripts_import_no_env_family(loaded):
    """Every module of dqn_core outside dqn_core/envs/ and every script reaches the families only through the
    registry, when it needs one (``family_for``, ``families()``): importing them all loads no family and no engine."""
    assert loaded["harness"] == [], loaded["harness"]


@pytest.mark.parametrize(("env_id", "pixels", "family"), [
    ("PongNoFrameskip-v4", True, "atari"), ("ALE/Breakout-v5", True, "atari"),
    ("dqn/GridWorldImage-v0", True, "atari"),  # no family owns it: the one that plays pixel models
    ("CartPole-v1", False, "classic"), ("dqn/GridWorld-v0", False, "classic"), ("LunarLander-v3", False, "classic"),
    ("VizdoomBasic-v1", True, "vizdoom"), ("VizdoomBasic-v1", False, "vizdoom"),  # DRQN's network has no CNN kind
    ("MiniGrid-MemoryS7-v0", False, "minigrid"), ("dqn/Crafter-v0", True, "crafter"),
    ("dqn/PokemonRed-v0", True, "pokemon"), ("MinAtar/Breakout-v0", False, "minatar"),
    ("popgym-RepeatFirstEasy-v0", False, "popgym"),
])
def test_each_env_id_goes_to_the_family_that_owns_it(env_id, pixels, family):
    assert family_for(env_id, pixels).name == family


def test_every_family_module_declares_its_family():
    assert sorted(f.name for f in families()) == ["atari", "classic", "crafter", "minatar", "minigrid", "pokemon",
                                                        "popgym", "vizdoom"]
    assert len({f.plays for f in families() if f.plays}) == 2  # one family for each kind of unowned model


def test_start_new_game_goes_through_the_life_loss_wrapper():
    env = make_atari_env("BreakoutNoFrameskip-v4", seed=0)
    env.reset(seed=0)
    lives = env.unwrapped.ale.lives()
    for _ in range(2000):  # play until the first life is lost
        _, _, terminated, _, _ = env.step(env.action_space.sample())
        if terminated:
            break
    assert env.unwrapped.ale.lives() == lives - 1
    env.reset()
    assert env.unwrapped.ale.lives() == lives - 1  # a life loss: the game goes on
    for _ in range(2000):
        _, _, terminated, _, _ = env.step(env.action_space.sample())
        if terminated:
            break
    start_new_game(env)
    env.reset()
    assert env.unwrapped.ale.lives() == lives  # a new game
    start_new_game(make_classic_env("CartPole-v1"))  # no life-loss layer: nothing to do


def test_episode_stats_counts_steps_where_there_is_no_frame_count():
    env = make_classic_env("CartPole-v1")
    env.reset(seed=0)
    total, steps = 0.0, 0
    while True:
        _, reward, terminated, truncated, info = env.step(0)
        total, steps = total + reward, steps + 1
        if terminated or truncated:
            break
    assert info["episode"] == {"r": total, "l": steps}
    assert isinstance(wrapper_chain(env)[0], EpisodeStats)


def test_unknown_ids_and_missing_extras_are_one_line(monkeypatch):
    with pytest.raises(UsageError, match="did you mean CartPole-v1"):
        gym_make("CartPol-v1")
    assert did_you_mean("PongNoFrameskip-v4", ["ALE/Pong-v5"], key=lambda s: "pong" if "Pong" in s else s) \
        == "ALE/Pong-v5"
    assert did_you_mean("zzzz", ["CartPole-v1"]) is None
    # Box2D missing: gymnasium's DependencyNotInstalled becomes one line naming our extra
    monkeypatch.setitem(sys.modules, "Box2D", None)
    for name in [m for m in sys.modules if m.startswith("gymnasium.envs.box2d")]:
        monkeypatch.delitem(sys.modules, name)
    with pytest.raises(UsageError) as refused:
        make_classic_env("LunarLander-v3")
    assert str(refused.value) == 'LunarLander-v3 needs a package that is not installed; install it with: ' \
                                 'pip install -e ".[box2d]"'


@pytest.mark.parametrize(("flags", "message"), [
    ({"hold_frames": 9, "action_frames": 4}, "--hold-frames 9 is longer than the step, --action-frames 4; hold"),
    ({"screen_size": (30, 45)}, "--screen-size needs a height and a width, each in [36, 1024]"),
    ({"screen_size": (84,)}, "--screen-size needs a height and a width"),
    ({"hold_frames": 4, "action_frames": 4, "screen_size": (36, 1024)}, None),
])
def test_check_args_runs_each_loaded_familys_own_flag_checks(flags, message):
    import dqn_core.envs.pokemon  # noqa: F401  (loaded, as their training files load them; no engine needed)
    import dqn_core.envs.vizdoom  # noqa: F401
    from dqn_core.run import check_args, within

    kinds = {"hold_frames": within(int, 1), "action_frames": within(int, 1), "screen_size": tuple[int, ...]}
    args = dataclasses.make_dataclass("Args", [(name, kinds[name]) for name in flags])(**flags)
    if message is None:
        check_args(args)
        return
    with pytest.raises(UsageError) as refused:
        check_args(args)
    assert str(refused.value).startswith(message) and "\n" not in str(refused.value)


def test_each_family_names_its_actions_where_it_can():
    q_values = importlib.import_module("scripts.q_values")
    assert q_values.action_names(make_classic_env("CartPole-v1"), "CartPole-v1", False) == ["push left", "push right"]
    assert q_values.action_names(make_classic_env("FrozenLake-v1"), "FrozenLake-v1", False) \
        == [f"action {i}" for i in range(4)]  # the family names none
    pong = q_values.action_names(make_atari_env("PongNoFrameskip-v4"), "PongNoFrameskip-v4", True)
    assert pong == ["noop", "fire", "right", "left", "rightfire", "leftfire"]
    grid = q_values.action_names(make_atari_env("dqn/GridWorldImage-v0"), "dqn/GridWorldImage-v0", True)
    assert grid == [f"action {i}" for i in range(4)]  # a pixel env the Atari family plays but cannot name


def test_an_older_checkpoints_top_level_env_state_keys_still_restore():
    """Checkpoints written before the Atari family captured its emulator kept it at the top, as "ale"."""
    env, again = make_atari_env("BreakoutNoFrameskip-v4"), make_atari_env("BreakoutNoFrameskip-v4")
    env.reset(seed=1)
    again.reset(seed=2)
    for _ in range(30):
        env.step(1)
    state = env_state(env)
    older = {**{k: v for k, v in state.items() if k != "captured"}, **state["captured"]}
    assert set(state["captured"]) <= {key for family in families() for key in family.state_keys}
    restore_env_state(again, older)
    for action in (2, 3, 1, 0, 2):
        assert np.array_equal(env.step(action)[0], again.step(action)[0])


def test_list_envs_lists_every_family_and_names_a_missing_engines_extra(monkeypatch):
    list_envs = importlib.import_module("scripts.list_envs")
    lines = list_envs.listing()
    for family in families():
        heads = [line for line in lines if line.startswith(f"# {family.name}: ")]
        extra = family.missing_extra()
        assert heads == ([f'# {family.name}: not installed; pip install -e ".[{extra}]" to list its ids'] if extra
                         else [f"# {family.name}: {len(family.offered_ids())} ids for {family.training_file} --env-id"])
    assert "CartPole-v1" in lines and "PongNoFrameskip-v4" in lines and lines[-1].endswith(" ids")
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "minatar" else real(name, *a))
    assert list_envs.listing(family="minatar") == ['# minatar: not installed; pip install -e ".[minatar]" to list '
                                                   'its ids', "# 0 ids"]
    with pytest.raises(UsageError, match="^--family 'v6' is not a family; use all or one of atari, classic"):
        list_envs.listing(family="v6")


def test_every_extra_the_tests_and_families_name_is_an_extra_of_the_project():
    extras = metadata("dqn").get_all("Provides-Extra")  # pyproject.toml's optional-dependencies, as installed
    named = {f.extra for f in families() if f.extra} | {e for f in families() for e in f.extras.values()}
    assert named | set(TOOLS.values()) <= set(extras), sorted(named | set(TOOLS.values()) - set(extras))
    assert all(bool(f.extra) == bool(f.engine) for f in families())  # an engine comes with the extra installing it
