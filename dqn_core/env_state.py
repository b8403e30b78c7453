"""Snapshot and restore the exact state of a (wrapped) gymnasium env, for exact resume.

``env_state(env)`` returns nested dicts of numpy arrays and plain values; ``restore_env_state(env,
state)`` puts them back into an env built the same way. Captured:

- every wrapper's plain attributes (numbers, bools, strings, None, numpy arrays): the frame stack,
  life counter, episode return, time-limit step count, ... of this project's and gymnasium's wrappers;
- the base env's random generator (``np_random``: no-op counts, CartPole's reset noise);
- for an env with a layer whose class has ``capture_state()`` / ``restore_state(state)`` methods
  (each family adds them where it can: Atari's ``MaxAndSkipEnv`` snapshots the emulator, Pokemon
  Red's PyBoy env and MiniGrid's view wrapper their games), what the innermost such layer returns;
  for other envs, the base env's plain attributes (CartPole's, Acrobot's, MountainCar's ``state``).

An older checkpoint may keep what a layer now captures at the state's top level, under the keys
its family names (``Family.state_keys``; the family that built the env is loaded): they go to that
layer's ``restore_state`` as before.

``state_fits(env, state)`` is False for a state saved from a differently wrapped env (an older
version of the wrappers, say): ``restore_env_state`` raises ``ValueError`` for it.

``restorable(env)`` is True only for those: other envs (Box2D's LunarLander keeps its physics
outside Python attributes) are not captured, and a resumed run starts a new episode.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from dqn_core.envs import loaded
from dqn_core.envs.common import wrapper_chain

_PLAIN = (bool, int, float, str, type(None))
# gymnasium's cache of env.spec (None until someone reads the spec), and its PassiveEnvChecker's copy of the first
# reset's output (kept until the first step has been checked): neither is the episode's state
_SKIPPED = {"_cached_spec", "_previous_data"}


def _plain_attributes(obj: Any) -> dict[str, Any]:
    state = {}
    for name, value in vars(obj).items():
        if name in _SKIPPED:
            continue
        if isinstance(value, np.ndarray):
            state[name] = value.copy()
        elif isinstance(value, np.generic):
            state[name] = value.item()
        elif isinstance(value, _PLAIN):
            state[name] = value
    return state


def _set_attributes(obj: Any, state: dict[str, Any]) -> None:
    for name, value in state.items():
        if name in _SKIPPED:
            continue
        current = getattr(obj, name, None)
        if isinstance(current, np.ndarray) and current.shape == np.shape(value):
            current[...] = np.asarray(value)  # keep preallocated buffers (and their views) in place
        elif isinstance(value, np.ndarray) or hasattr(value, "numpy"):
            setattr(obj, name, np.array(value))
        else:
            setattr(obj, name, value)


def _capturer(env: gym.Env) -> Any:
    """The innermost layer whose class can capture the episode itself, or None."""
    return next((layer for layer in reversed(wrapper_chain(env)) if hasattr(type(layer), "capture_state")), None)


def restorable(env: gym.Env) -> bool:
    """True for envs with a layer that captures the episode, and gymnasium's classic-control envs."""
    base = env.unwrapped
    return _capturer(env) is not None or type(base).__module__.startswith("gymnasium.envs.classic_control")


def state_fits(env: gym.Env, state: dict[str, Any]) -> bool:
    """True if ``state`` came from an env wrapped the same way: same layers, same attribute names."""
    wrappers = wrapper_chain(env)[:-1]
    saved = [set(attributes) - _SKIPPED for attributes in state["wrappers"]]  # older checkpoints kept the checker's
    return saved == [set(_plain_attributes(w)) for w in wrappers]


def env_state(env: gym.Env) -> dict[str, Any]:
    *wrappers, base = wrapper_chain(env)
    state: dict[str, Any] = {
        "wrappers": [_plain_attributes(w) for w in wrappers],
        "np_random": base.np_random.bit_generator.state,
    }
    if (capturer := _capturer(env)) is not None:
        state["captured"] = capturer.capture_state()
    else:
        state["base"] = _plain_attributes(base)
    return state


def restore_env_state(env: gym.Env, state: dict[str, Any]) -> None:
    *wrappers, base = wrapper_chain(env)
    if not state_fits(env, state):
        raise ValueError("env state was saved from a differently wrapped env")
    for wrapper, attributes in zip(wrappers, state["wrappers"], strict=True):
        _set_attributes(wrapper, attributes)
    base.np_random.bit_generator.state = state["np_random"]
    older = {key: state[key] for family in loaded() for key in family.state_keys if key in state}
    if older:  # a checkpoint written before the family's layer captured these itself
        state = {**state, "captured": older}
    if "captured" in state:
        _capturer(env).restore_state(state["captured"])
    else:
        _set_attributes(base, state["base"])
