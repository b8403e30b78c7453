"""Atari preprocessing: small hand-written gymnasium wrappers and ``make_atari_env``.

``make_atari_env`` wraps a raw ALE environment in this order, innermost first::

    NoopResetEnv (noop_max > 0) -> MaxAndSkipEnv -> EpisodeStats -> EpisodicLifeEnv (episodic_life)
    -> FireResetEnv (game has FIRE) -> WarpFrame -> ClipRewardEnv (clip_reward)
    -> FrameStack (frame_stack >= 1)

What each wrapper guarantees:

- ``NoopResetEnv(env, noop_max=30)``: every reset is followed by ``n`` single-frame NOOPs,
  ``n`` uniform in ``[1, noop_max]`` drawn from ``env.unwrapped.np_random`` (so
  ``reset(seed=...)`` makes it reproducible). ``last_noops`` holds the last ``n``; the
  reset's info carries what they scored as ``info["noop_reward"]`` (Skiing scores every frame).
- ``MaxAndSkipEnv(env, skip=4)``: one agent step plays the action for ``skip`` emulator
  frames, sums the rewards and returns the pixel-wise max of the last two frames (Atari
  sprites flicker between frames). If the game ends (or hits its frame limit) before the
  last frame, it stops there and returns that frame. Its info holds the ALE env's keys
  (``lives``, ``episode_frame_number``, ``frame_number``). It calls the ALE itself and
  fetches only the two screens it uses, which needs two private attributes of ale_py's
  ``AtariEnv`` (``_action_set``, ``_obs_type``; ale-py 0.9 to 0.12 have them, and the tests
  run it on the installed one). When they are missing, or a layer between it and the ALE env
  steps (it would be bypassed), it falls back to the env's public ``step``, frame by frame:
  slower, the same result (a test checks both paths agree). ``direct`` says which path runs.
  ``capture_state()`` / ``restore_state()`` snapshot the emulator (``ale.cloneState(include_rng=True)``)
  for exact resume.
- ``EpisodeStats`` (from ``dqn_core.envs``): ``info["episode"]`` with the raw return of the
  whole game (all lives, the reset's no-ops included) and its number of emulator frames. It
  sits under the life-loss and clipping wrappers, so they never touch these numbers.
- ``EpisodicLifeEnv(env)``: losing a life returns ``terminated=True`` (a learning signal),
  but the game goes on: ``reset()`` then only takes one NOOP step. It truly resets the
  game when it is really over, when a seed is passed, or after ``new_game()``.
- ``FireResetEnv(env)``: after reset, presses FIRE (action 1) then action 2, as the usual
  DQN wrappers do; games such as Breakout do not start until FIRE is pressed.
- ``ClipRewardEnv(env)``: reward becomes its sign, a float in ``{-1.0, 0.0, 1.0}``.
- ``WarpFrame(env, size=84)``: RGB frame -> grayscale -> ``(size, size)`` uint8.
- ``FrameStack(env, k=4)`` (from ``dqn_core.envs``): uint8 observations of shape ``(k, size, size)``, channels
  first, oldest frame first. At reset the stack holds ``k`` copies of the first frame
  (the first frame is REPEATED, never zero-padded: this is a project-wide convention the
  replay buffer relies on when it rebuilds stacks near an episode start). Every call
  returns a new array that later steps never modify, so ``obs`` and ``next_obs`` can be
  stored as they are.

Public API::

    make_atari_env(env_id, seed=None, *, frame_stack=4, noop_max=30, frame_skip=4,
                   episodic_life=True, clip_reward=True, screen_size=84,
                   render_mode=None) -> gym.Env
    list_atari_env_ids() -> list[str]
    action_names(env_id, env) -> list[str] | None   # the ALE's, lower case (scripts/q_values.py)

``make_atari_env`` accepts ``*NoFrameskip-v4`` ids and ``ALE/*-v5`` ids, and any other registered id whose
observations are already ``(84, 84)`` uint8 frames (``dqn/GridWorldImage-v0``), which it only stacks
(``make_image_env``). For v5 ids it
passes ``frameskip=1, repeat_action_probability=0.0`` to ``gym.make``: v5 would otherwise
skip 4 frames itself on top of ``MaxAndSkipEnv``'s 4 (16 frames per agent step), and its
sticky actions (0.25) would make results differ from the NoFrameskip-v4 pipeline this
preprocessing was validated with. Both families end the game at 108,000 emulator frames.

Seeding: ``make_atari_env(..., seed=s)`` only seeds ``action_space`` and
``observation_space``. The caller must pass the seed to the first reset,
``env.reset(seed=s)``, which seeds the emulator and the no-op draws.

Every wrapper records its constructor arguments, so ``gym.make(env.spec)`` rebuilds the same
chain and ``gymnasium.utils.env_checker.check_env`` passes (a test runs it on v4 and v5 ids).
"""

from __future__ import annotations

import re
from typing import Any, SupportsFloat

import ale_py
import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import RecordConstructorArgs

from dqn_core.envs import Family
from dqn_core.envs.common import (  # FrameStack lives in envs: every pixel family stacks with it
    EpisodeStats,
    FrameStack,
    Info,
    Step,
    check_discrete,
    did_you_mean,
    seed_spaces,
    wrapper_chain,
)
from dqn_core.errors import UsageError

ale_py.ALEInterface.setLoggerMode(ale_py.LoggerMode.Error)  # no version banner on every env

__all__ = [
    "ClipRewardEnv",
    "EpisodicLifeEnv",
    "FireResetEnv",
    "FrameStack",
    "MaxAndSkipEnv",
    "NoopResetEnv",
    "WarpFrame",
    "list_atari_env_ids",
    "make_atari_env",
]

LIST_ENVS_HINT = "list ids with: python scripts/list_envs.py"


class NoopResetEnv(gym.Wrapper, RecordConstructorArgs):
    """After each reset, takes a random number of NOOPs in ``[1, noop_max]``."""

    def __init__(self, env: gym.Env, noop_max: int = 30) -> None:
        RecordConstructorArgs.__init__(self, noop_max=noop_max)
        gym.Wrapper.__init__(self, env)
        assert noop_max >= 1
        assert env.unwrapped.get_action_meanings()[0] == "NOOP"
        self.noop_max = noop_max
        self.last_noops = 0

    def reset(self, *, seed: int | None = None, options: Info | None = None) -> tuple[np.ndarray, Info]:
        obs, info = self.env.reset(seed=seed, options=options)
        # Draw after the inner reset: reset(seed=...) has just reseeded np_random.
        self.last_noops = int(self.unwrapped.np_random.integers(1, self.noop_max + 1))
        noop_reward = 0.0
        for _ in range(self.last_noops):
            obs, reward, terminated, truncated, info = self.env.step(0)
            noop_reward += float(reward)
            if terminated or truncated:
                # No seed here: reseeding would replay the same game-ending no-ops.
                obs, info = self.env.reset(options=options)
                noop_reward = 0.0
        return obs, {**info, "noop_reward": noop_reward}


def _emulator(env: gym.Env) -> tuple[Any, np.ndarray, Any] | None:
    """(ALE, action table, screen getter) when MaxAndSkipEnv may call the emulator itself, else None.

    That needs ale_py's private ``_action_set`` and ``_obs_type`` (ale-py 0.9 to 0.12 have them)
    and no layer between MaxAndSkipEnv and the ALE env that steps (it would be bypassed)."""
    base = env.unwrapped
    action_set, obs_type = getattr(base, "_action_set", None), getattr(base, "_obs_type", None)
    if action_set is None or obs_type not in ("rgb", "grayscale"):
        return None
    for layer in wrapper_chain(env)[:-1]:
        passive = isinstance(layer, (gym.wrappers.OrderEnforcing, gym.wrappers.PassiveEnvChecker))
        if not passive and type(layer).step is not gym.Wrapper.step:
            return None
    return base.ale, action_set, base.ale.getScreenRGB if obs_type == "rgb" else base.ale.getScreenGrayscale


class MaxAndSkipEnv(gym.Wrapper, RecordConstructorArgs):
    """Plays each action for ``skip`` emulator frames; returns the max of the last two frames."""

    def __init__(self, env: gym.Env, skip: int = 4) -> None:
        RecordConstructorArgs.__init__(self, skip=skip)
        gym.Wrapper.__init__(self, env)
        assert skip >= 1
        base = env.unwrapped
        space = env.observation_space
        if not isinstance(base, ale_py.env.AtariEnv) or not isinstance(env.action_space, spaces.Discrete) \
                or not (isinstance(space, spaces.Box) and space.dtype == np.uint8 and len(space.shape) >= 2):
            raise TypeError(f"MaxAndSkipEnv needs a discrete ale_py Atari env with rgb or grayscale frames, got {base}")
        if getattr(base, "_frameskip", 1) != 1:
            raise TypeError(f"MaxAndSkipEnv does the frame skipping; make the env with frameskip=1, "
                            f"not {base._frameskip!r}")
        self.skip = skip
        self._frames = np.zeros((2, *space.shape), dtype=np.uint8)
        self._emulator = _emulator(env)

    def capture_state(self) -> dict[str, np.ndarray]:
        """The emulator's whole state, its random generator included (``dqn_core.env_state``, exact resume)."""
        return {"ale": np.frombuffer(self.unwrapped.ale.cloneState(include_rng=True).serialize(), np.uint8).copy()}

    def restore_state(self, state: dict[str, Any]) -> None:
        self.unwrapped.ale.restoreState(ale_py.ALEState(np.asarray(state["ale"], dtype=np.uint8).tobytes()))

    @property
    def direct(self) -> bool:
        """True when it calls the emulator itself; False: through the env's public step, frame by frame."""
        return self._emulator is not None

    def step(self, action: int) -> Step:
        if self._emulator is None:
            return self._public_step(action)
        # Straight to the emulator: the env's own step would fetch a screen for every frame.
        ale, action_set, grab = self._emulator
        ale_action = action_set[action]
        total_reward = 0.0
        grabbed = 0
        for frame in range(self.skip):
            total_reward += ale.act(ale_action)
            game_over = ale.game_over()  # the game ended, or hit its frame limit (truncation)
            if game_over or frame >= self.skip - 2:
                grab(self._frames[grabbed])
                grabbed += 1
            if game_over:
                break
        obs = self._frames[0].copy() if grabbed == 1 else np.maximum(self._frames[0], self._frames[1])
        info = {"lives": ale.lives(), "episode_frame_number": ale.getEpisodeFrameNumber(),
                "frame_number": ale.getFrameNumber()}
        return obs, total_reward, ale.game_over(with_truncation=False), ale.game_truncated(), info

    def _public_step(self, action: int) -> Step:
        """The same step through ``env.step``: slower (a screen per frame), the same result."""
        total_reward = 0.0
        for frame in range(self.skip):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total_reward += float(reward)
            if (terminated or truncated) and frame < self.skip - 1:
                return obs, total_reward, terminated, truncated, info  # the frame it ended on, alone
            if frame == self.skip - 2:
                self._frames[0] = obs
        obs = np.maximum(self._frames[0], obs) if self.skip > 1 else obs
        return obs, total_reward, terminated, truncated, info


class EpisodicLifeEnv(gym.Wrapper, RecordConstructorArgs):
    """Signals ``terminated=True`` on life loss; only resets the game when it is over."""

    def __init__(self, env: gym.Env) -> None:
        RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        self.lives = 0
        self.was_real_done = True

    def step(self, action: int) -> Step:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.was_real_done = terminated or truncated
        lives = self.unwrapped.ale.lives()
        # lives == 0 is the real game over, already signalled by the game itself.
        if 0 < lives < self.lives:
            terminated = True
        self.lives = lives
        return obs, reward, terminated, truncated, info

    def reset(self, *, seed: int | None = None, options: Info | None = None) -> tuple[np.ndarray, Info]:
        if self.was_real_done or seed is not None:
            obs, info = self.env.reset(seed=seed, options=options)
        else:
            # A life was lost: keep playing the same game, one NOOP to get a fresh frame.
            obs, _, terminated, truncated, info = self.env.step(0)
            if terminated or truncated:
                obs, info = self.env.reset(options=options)
        self.was_real_done = False
        self.lives = self.unwrapped.ale.lives()
        return obs, info

    def new_game(self) -> None:
        """Make the next ``reset()`` start a new game, even if lives are left (see ``envs.start_new_game``)."""
        self.was_real_done = True


class FireResetEnv(gym.Wrapper, RecordConstructorArgs):
    """After reset, presses FIRE (action 1) then action 2 to start the game."""

    def __init__(self, env: gym.Env) -> None:
        RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        meanings = env.unwrapped.get_action_meanings()
        assert len(meanings) >= 3 and meanings[1] == "FIRE"

    def reset(self, *, seed: int | None = None, options: Info | None = None) -> tuple[np.ndarray, Info]:
        obs, info = self.env.reset(seed=seed, options=options)
        for action in (1, 2):
            obs, _, terminated, truncated, info = self.env.step(action)
            if terminated or truncated:  # rare: start over, without reseeding
                return self.reset(options=options)
        return obs, info


class ClipRewardEnv(gym.RewardWrapper, RecordConstructorArgs):
    """Replaces the reward by its sign: -1.0, 0.0 or 1.0."""

    def __init__(self, env: gym.Env) -> None:
        RecordConstructorArgs.__init__(self)
        gym.RewardWrapper.__init__(self, env)

    def reward(self, reward: SupportsFloat) -> float:
        return float(np.sign(float(reward)))


class WarpFrame(gym.ObservationWrapper, RecordConstructorArgs):
    """RGB frame -> grayscale, resized to ``(size, size)`` uint8 with area interpolation."""

    def __init__(self, env: gym.Env, size: int = 84) -> None:
        RecordConstructorArgs.__init__(self, size=size)
        gym.ObservationWrapper.__init__(self, env)
        self.size = size
        self.observation_space = spaces.Box(low=0, high=255, shape=(size, size), dtype=np.uint8)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        gray = cv2.cvtColor(observation, cv2.COLOR_RGB2GRAY)
        return cv2.resize(gray, (self.size, self.size), interpolation=cv2.INTER_AREA)


def list_atari_env_ids() -> list[str]:
    """All registered ``*NoFrameskip-v4`` and ``ALE/*-v5`` ids, sorted."""
    gym.register_envs(ale_py)
    return sorted(
        env_id
        for env_id in gym.registry
        if env_id.endswith("NoFrameskip-v4") or (env_id.startswith("ALE/") and env_id.endswith("-v5"))
    )


def _game_key(env_id: str) -> str:
    """'ALE/Pong-v5', 'PongNoFrameskip-v4', 'pong' -> 'pong'."""
    name = re.sub(r"-v\d+$", "", env_id.removeprefix("ALE/"))
    return name.replace("NoFrameskip", "").replace("Deterministic", "").lower()


def _unknown_id_message(env_id: str, known: list[str]) -> str:
    # Match on the game name, then suggest an id of the family the user seems to want.
    message = f"unknown Atari env id {env_id!r}; "
    match = did_you_mean(env_id, known, key=_game_key)
    if match is not None:
        want_v5 = env_id.startswith("ALE/")
        candidates = sorted((k for k in known if _game_key(k) == _game_key(match)),
                            key=lambda c: c.startswith("ALE/") != want_v5)
        message += f"did you mean {candidates[0]}? "
    return message + LIST_ENVS_HINT


def make_image_env(env: gym.Env, env_id: str, seed: int | None = None, frame_stack: int = 4) -> gym.Env:
    """A non-Atari env that already gives ``(84, 84)`` uint8 frames (the GridWorld's image view): only
    ``EpisodeStats`` and ``FrameStack``, so the Atari files, their CNN and their frame buffer train on it."""
    check_discrete(env, env_id)
    env = EpisodeStats(env)
    if frame_stack >= 1:
        env = FrameStack(env, k=frame_stack)
    seed_spaces(env, seed)
    return env


def make_atari_env(
    env_id: str,
    seed: int | None = None,
    *,
    frame_stack: int = 4,
    noop_max: int = 30,
    frame_skip: int = 4,
    episodic_life: bool = True,
    clip_reward: bool = True,
    screen_size: int = 84,
    render_mode: str | None = None,
) -> gym.Env:
    """Builds the standard DQN Atari pipeline (see the module docstring for the order).

    ``seed`` seeds the action and observation spaces only; pass it to the first
    ``env.reset(seed=seed)`` as well to seed the emulator and the no-ops.
    """
    known = list_atari_env_ids()
    if env_id not in known:
        if env_id in gym.registry and "ale_py" not in str(gym.registry[env_id].entry_point):
            env = gym.make(env_id, render_mode=render_mode)
            space = env.observation_space
            if isinstance(space, spaces.Box) and space.dtype == np.uint8 and space.shape == (screen_size,) * 2:
                return make_image_env(env, env_id, seed, frame_stack)
            raise UsageError(f"{env_id} is not an Atari game; use algos/dqn_cartpole.py for vector observations "
                             f"(the pixel files take other envs only if they give ({screen_size}, {screen_size}) "
                             "uint8 frames)")
        raise UsageError(_unknown_id_message(env_id, known))
    make_kwargs: dict[str, Any] = {}
    if env_id.startswith("ALE/"):
        # Frame skipping only in MaxAndSkipEnv, and no sticky actions (see module docstring).
        make_kwargs = {"frameskip": 1, "repeat_action_probability": 0.0}
    env: gym.Env = gym.make(env_id, render_mode=render_mode, **make_kwargs)

    if noop_max > 0:
        env = NoopResetEnv(env, noop_max=noop_max)
    env = MaxAndSkipEnv(env, skip=frame_skip)
    env = EpisodeStats(env)
    if episodic_life:
        env = EpisodicLifeEnv(env)
    if "FIRE" in env.unwrapped.get_action_meanings():
        env = FireResetEnv(env)
    env = WarpFrame(env, size=screen_size)
    if clip_reward:
        env = ClipRewardEnv(env)
    if frame_stack >= 1:
        env = FrameStack(env, k=frame_stack)

    seed_spaces(env, seed)
    return env


def model_env(env_id: str, trained: dict[str, Any], network: dict[str, Any], seed: int | None = None,
              render_mode: str | None = None) -> gym.Env:
    """The env a pixel model plays: the Atari pipeline, or ``make_image_env`` for another 84x84 frame env."""
    return make_atari_env(env_id, seed=seed, frame_stack=trained["frame_stack"], render_mode=render_mode)


def action_names(env_id: str, env: gym.Env) -> list[str] | None:
    """The ALE's name of each action ("noop", "fire", "upright", ...), or None for a pixel env that is not a game."""
    meanings = getattr(env.unwrapped, "get_action_meanings", None)
    return [m.lower() for m in meanings()] if meanings is not None else None


FAMILY = Family("atari", model_env, ids=r"^ALE/|NoFrameskip-v\d+$", plays="pixels",
                register=lambda: gym.register_envs(ale_py), training_file="algos/dqn_atari.py",
                raw_steps="raw emulator frames: an agent step of algos/dqn_atari.py is 4 of them",
                env_ids=list_atari_env_ids, action_names=action_names,
                state_keys=("ale",))  # older checkpoints kept the emulator at the env state's top level
