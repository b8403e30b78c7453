"""ViZDoom from the first-person screen: our wrappers around the ``vizdoom`` package's gymnasium envs.

``make_vizdoom_env(env_id, seed=None, *, frame_stack=4, frame_skip=4, screen_size=(84, 84),
actions=None, resolution="RES_160X120", render_mode=None)`` builds, innermost first::

    vizdoom's VizdoomScenarioEnv (frame_skip, MultiBinary buttons, headless)
    -> DoomTimeout -> ButtonActions -> DoomScreen -> EpisodeStats -> FrameStack (frame_stack >= 1)

What each layer guarantees:

- The engine repeats each action for ``frame_skip`` game tics itself and returns their summed
  reward (ViZDoom's own frame repeat, much faster than stepping tic by tic). It renders at
  ``resolution`` (160x120 by default: twice as fast here as the scenarios' 320x240, and the frame
  is shrunk to 84x84 anyway). No window is opened.
- ``DoomTimeout(env)``: ViZDoom ends an episode that reaches the scenario's timeout with both
  ``terminated=True`` and ``truncated=True``. Only a real end (the monster killed, the player dead,
  the goal reached) may stop bootstrapping, so a timeout becomes ``terminated=False,
  truncated=True``; ``info["timeout"]`` says which happened.
- ``ButtonActions(env, actions)``: ``Discrete(len(actions))`` over a chosen list of button presses,
  not every combination of buttons. Each action is a button name or names joined by ``+``
  (``"MOVE_FORWARD+TURN_LEFT"``), or ``"NOOP"`` for none; the default is each of the scenario's
  buttons alone. An unknown name is one error line listing the scenario's buttons. ``meanings``
  holds the names.
- ``DoomScreen(env, size=(84, 84))``: the observation dict's ``"screen"`` -> grayscale ->
  ``(height, width)`` uint8 (``(30, 45)`` is what ViZDoom's own PyTorch example uses). The step
  that ends an episode has no screen (ViZDoom returns zeros there): the layer returns the last
  screen it saw instead, so a timeout bootstraps from the true last view, not a black frame.
- ``EpisodeStats`` and ``FrameStack`` from ``dqn_core.envs``, as for Atari: the raw return and the
  length of every episode in ``info["episode"]``; ``k`` frames, the first repeated at reset.

``model_env(env_id, trained, network, seed, render_mode)`` builds the env a trained model plays,
from the args it was trained with (``dqn_core.experiment.env_for_model``). ``check_flags(args)``
refuses a ``--screen-size`` the Nature CNN cannot read, in one line, before anything is built
(``dqn_core.run.check_args``); ``action_names(env_id, env)`` is ``ButtonActions.meanings``.

The engine's state cannot be captured (``dqn_core.env_state.restorable`` is False), so a resumed
run starts a new episode. ``vizdoom`` is the optional extra ``.[vizdoom]``; without it,
``make_vizdoom_env`` is one error line that names it.
"""

from __future__ import annotations

from typing import Any

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import RecordConstructorArgs

from dqn_core.envs import Family
from dqn_core.envs.common import EpisodeStats, FrameStack, Step, did_you_mean, seed_spaces, wrapper_chain
from dqn_core.errors import UsageError

MISSING = 'ViZDoom is not installed; install it with: pip install -e ".[vizdoom]"'


def _register() -> None:
    try:
        import vizdoom.gymnasium_wrapper  # noqa: F401  (registers the Vizdoom*-v1 ids)
    except ImportError:
        raise UsageError(MISSING) from None


def list_vizdoom_env_ids() -> list[str]:
    """The registered single-action ViZDoom ids (``Vizdoom*-v1``), sorted."""
    _register()
    return sorted(i for i in gym.registry if i.startswith("Vizdoom") and i.endswith("-v1") and "MultiBinary" not in i)


def is_vizdoom_id(env_id: str) -> bool:
    return env_id.startswith("Vizdoom")


class DoomTimeout(gym.Wrapper, RecordConstructorArgs):
    """A timeout is a truncation only: ``terminated`` stays True for real ends alone."""

    def __init__(self, env: gym.Env) -> None:
        RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)

    def step(self, action: Any) -> Step:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = {**info, "timeout": bool(truncated)}
        return obs, reward, bool(terminated and not truncated), bool(truncated), info


class ButtonActions(gym.ActionWrapper, RecordConstructorArgs):
    """Discrete actions, each a fixed set of buttons pressed together for the step."""

    def __init__(self, env: gym.Env, actions: list[str] | tuple[str, ...] | None = None) -> None:
        RecordConstructorArgs.__init__(self, actions=None if actions is None else list(actions))
        gym.ActionWrapper.__init__(self, env)
        if not isinstance(env.action_space, spaces.MultiBinary):
            raise TypeError(f"ButtonActions needs the MultiBinary buttons of ViZDoom, got {env.action_space}")
        buttons = [b.name for b in env.unwrapped.game.get_available_buttons()]
        actions = list(actions) if actions else buttons
        self.meanings = actions
        self._presses = np.zeros((len(actions), len(buttons)), dtype=np.int8)
        for i, action in enumerate(actions):
            if action == "NOOP":  # no button pressed: a row of zeros
                continue
            for name in action.split("+"):
                if name not in buttons:
                    close = did_you_mean(name, buttons)
                    hint = f"did you mean {close}? " if close else ""
                    raise UsageError(f"unknown button {name!r} in action {action!r}; {hint}this scenario has "
                                     f"{', '.join(buttons)} (join buttons pressed together with +; NOOP presses none)")
                self._presses[i, buttons.index(name)] = 1
        self.action_space = spaces.Discrete(len(actions))

    def action(self, action: int) -> np.ndarray:
        return self._presses[int(action)].copy()


class DoomScreen(gym.ObservationWrapper, RecordConstructorArgs):
    """The screen as a ``(height, width)`` grayscale uint8 frame; the last one again when the episode is over."""

    def __init__(self, env: gym.Env, size: tuple[int, int] | list[int] = (84, 84)) -> None:
        RecordConstructorArgs.__init__(self, size=tuple(size))
        gym.ObservationWrapper.__init__(self, env)
        self.size = (int(size[0]), int(size[1]))
        self.observation_space = spaces.Box(0, 255, self.size, dtype=np.uint8)
        self.last = np.zeros(self.size, dtype=np.uint8)

    def observation(self, observation: dict) -> np.ndarray:
        if self.env.unwrapped.state is None:  # the final step: ViZDoom has no screen, only zeros
            return self.last
        screen = observation["screen"]
        gray = screen[..., 0] if screen.shape[-1] == 1 else cv2.cvtColor(screen, cv2.COLOR_RGB2GRAY)
        # a new array each step, never written to afterwards: returning it (again at the end) is safe
        self.last = cv2.resize(gray, (self.size[1], self.size[0]), interpolation=cv2.INTER_AREA)
        return self.last


def make_vizdoom_env(
    env_id: str,
    seed: int | None = None,
    *,
    frame_stack: int = 4,
    frame_skip: int = 4,
    screen_size: tuple[int, int] | list[int] = (84, 84),
    actions: list[str] | None = None,
    resolution: str = "RES_160X120",
    render_mode: str | None = None,
) -> gym.Env:
    """Builds the pipeline of the module docstring. ``seed`` seeds the spaces; pass it to the first
    ``env.reset(seed=seed)`` as well to seed the game."""
    known = list_vizdoom_env_ids()
    if env_id not in known:
        close = did_you_mean(env_id, known)
        hint = f"did you mean {close}? " if close else ""
        raise UsageError(f"unknown ViZDoom id {env_id!r}; {hint}known: {', '.join(known)}")
    import vizdoom

    if not hasattr(vizdoom.ScreenResolution, resolution):
        raise UsageError(f"unknown ViZDoom screen resolution {resolution!r}; for example RES_160X120 or RES_320X240")
    env: gym.Env = gym.make(env_id, frame_skip=frame_skip, max_buttons_pressed=0, render_mode=render_mode,
                            screen_resolution=resolution)
    env = DoomTimeout(env)
    env = ButtonActions(env, actions)
    env = DoomScreen(env, size=screen_size)
    env = EpisodeStats(env)
    if frame_stack >= 1:
        env = FrameStack(env, k=frame_stack)
    seed_spaces(env, seed)
    return env


def model_env(env_id: str, trained: dict[str, Any], network: dict[str, Any], seed: int | None = None,
              render_mode: str | None = None) -> gym.Env:
    """The env a model plays, from the args it was trained with (``dqn_core.experiment.env_for_model``)."""
    recurrent = network["kind"] == "recurrent"  # DRQN: one frame a step, its size in the network's obs shape
    size = tuple(network["obs_shape"][1:]) if recurrent else network.get("frame_size", (84, 84))
    return make_vizdoom_env(env_id, seed=seed, frame_stack=1 if recurrent else trained["frame_stack"],
                            frame_skip=trained.get("frame_skip", 4), screen_size=size,
                            actions=trained.get("actions"), render_mode=render_mode)


def check_flags(args: dict[str, Any]) -> None:
    """``--screen-size``: a height and a width the Nature CNN reads (``dqn_core.run.check_args``)."""
    size = args.get("screen_size")
    if size is not None and not (len(size) == 2 and all(36 <= x <= 1024 for x in size)):
        raise UsageError(f"--screen-size needs a height and a width, each in [36, 1024] (the Nature CNN's smallest "
                         f"input is 36x36), got {' '.join(map(str, size))}")


def action_names(env_id: str, env: gym.Env) -> list[str]:
    """The button presses of ``ButtonActions``, lower case ("move_left+attack")."""
    layer = next(layer for layer in wrapper_chain(env) if isinstance(layer, ButtonActions))
    return [m.lower() for m in layer.meanings]


FAMILY = Family("vizdoom", model_env, ids=r"^Vizdoom", register=_register, training_file="algos/dqn_vizdoom.py",
                extra="vizdoom", engine="vizdoom", env_ids=list_vizdoom_env_ids, action_names=action_names,
                check_args=check_flags)
