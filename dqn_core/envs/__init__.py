"""The env families, one module each, and the registry through which the harness reaches them.

- ``common``    -- what every family shares: ``EpisodeStats``, ``FrameStack``, ``gym_make``, ...
- ``classic``   -- the task ladder's vector tasks (classic control, toy text, Box2D): ``make_classic_env``.
- ``gridworld`` -- ``GridWorld``, a text map as a gymnasium env, and ``value_iteration``.
- ``atari``     -- the DQN Atari wrappers and ``make_atari_env``.
- ``vizdoom``   -- ViZDoom's scenarios from the screen (extra ``vizdoom``).
- ``pokemon``   -- Pokemon Red on PyBoy, your own ROM (extra ``pyboy``).
- ``minigrid``  -- MiniGrid's Memory tasks, the agent's partial view (extra ``minigrid``).
- ``crafter``   -- Crafter, with its achievements and score (extra ``crafter``).
- ``minatar``   -- MinAtar's five games on a 10x10 grid, one channel per object (extra ``minatar``).
- ``popgym``    -- POPGym's partially observable vector tasks, e.g. RepeatFirstEasy (extra ``popgym``).

Each family module ends with ``FAMILY = Family(...)``: which env ids it owns, how it rebuilds the
env a saved model plays, how it puts its ids into gymnasium's registry, which extra installs what
it needs, its training file, and what the scripts and the harness ask of it (its ids for
``scripts/list_envs.py``, its action names for ``scripts/q_values.py``, its own flag checks for
``dqn_core.run.check_args``, the env-state keys of older checkpoints). ``families()`` finds every
module of this package that declares one, so adding a family adds no line anywhere else; the
harness (``dqn_core.experiment``, ``dqn_core.run``, ``dqn_core.env_state``) and the scripts ask
``family_for(env_id)``, ``families()`` or ``loaded()`` and never import a family by name. Env-state
capture for exact resume is a layer's own ``capture_state`` / ``restore_state`` (``dqn_core.env_state``).
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import pkgutil
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Family:
    """What the harness needs from an env family (see the package docstring)."""

    name: str
    model_env: Callable[..., Any]
    """``model_env(env_id, trained_args, network_config, seed, render_mode)``: the env a saved model plays"""
    ids: str = ""
    """a regular expression (``re.search``) matching the env ids this family builds; "" for none"""
    plays: str = ""
    """"pixels" or "vectors": this family plays such models whose env id no family owns"""
    register: Callable[[], None] | None = None
    """puts the family's ids into gymnasium's registry (UsageError naming the extra if its engine is missing)"""
    extras: dict[str, str] = field(default_factory=dict)
    """gymnasium entry-point module -> the extra of this project that installs what it needs (for some of its ids:
    Box2D's tasks of the classic family; the whole family's engine is ``extra``)"""
    training_file: str = ""
    """the file in algos/ to start from for its tasks (``scripts/check_task.py`` names it)"""
    raw_steps: str = ""
    """what one step of the bare env is, when it is not one agent step (``scripts/check_task.py``)"""
    extra: str = ""
    """the extra of this project that installs the family's engine; "" when the runtime dependencies are enough"""
    engine: str = ""
    """the module its engine imports as: where it is not installed, ``missing_extra()`` names ``extra``"""
    env_ids: Callable[[], list[str]] | None = None
    """the ids it offers (``scripts/list_envs.py``); None: those of gymnasium's registry it owns, after ``register``"""
    action_names: Callable[[str, Any], list[str] | None] | None = None
    """``action_names(env_id, env)``: a name per action of an env it built (``scripts/q_values.py``), or None"""
    check_args: Callable[[dict[str, Any]], None] | None = None
    """called by ``dqn_core.run.check_args`` with ``vars(args)`` once the family is loaded: checks the flags of its
    training files that it finds there, raising a one-line UsageError"""
    state_keys: tuple[str, ...] = ()
    """top-level keys of env states in checkpoints written before its layer captured them itself
    (``dqn_core.env_state`` hands them to that layer's ``restore_state``)"""

    def owns(self, env_id: str) -> bool:
        return bool(self.ids) and re.search(self.ids, env_id) is not None

    def missing_extra(self) -> str | None:
        """``extra``, if the family's engine is not installed; else None."""
        return self.extra if self.engine and importlib.util.find_spec(self.engine) is None else None

    def offered_ids(self) -> list[str]:
        """The ids it offers, sorted (call it only when ``missing_extra()`` is None)."""
        if self.env_ids is not None:
            return sorted(self.env_ids())
        if self.register is not None:
            self.register()
        import gymnasium as gym

        return sorted(env_id for env_id in gym.registry if self.owns(env_id))


@functools.cache
def families() -> tuple[Family, ...]:
    """Every family of this package, in module-name order."""
    found = []
    for module in pkgutil.iter_modules(__path__):
        family = getattr(importlib.import_module(f"{__name__}.{module.name}"), "FAMILY", None)
        if isinstance(family, Family):
            found.append(family)
    return tuple(found)


def loaded() -> tuple[Family, ...]:
    """The families whose modules this process has imported already (a training file imports its own)."""
    modules = [module for name, module in list(sys.modules.items()) if name.startswith(f"{__name__}.")]
    return tuple(module.FAMILY for module in modules if isinstance(getattr(module, "FAMILY", None), Family))


def owner(env_id: str) -> Family | None:
    """The family whose ids include ``env_id``, if one does."""
    return next((family for family in families() if family.owns(env_id)), None)


def family_for(env_id: str, pixels: bool) -> Family:
    """The family that owns ``env_id``; else the one that plays pixel (or vector) models."""
    return owner(env_id) or next(family for family in families() if family.plays == ("pixels" if pixels else "vectors"))


def register_all() -> None:
    """Every family's ids into gymnasium's registry, skipping families whose engine is not installed."""
    from dqn_core.errors import UsageError

    for family in families():
        if family.register is not None:
            try:
                family.register()
            except UsageError:
                pass


def extra_for_entry_point(entry_point: str) -> str | None:
    """The extra that installs what a gymnasium entry point needs, if a family names one."""
    for family in families():
        for module, extra in family.extras.items():
            if entry_point.startswith(module):
                return extra
    return None
