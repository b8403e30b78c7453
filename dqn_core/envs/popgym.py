"""POPGym (Morad et al. 2023): small partially observable tasks, for the vector files and memory.

Its ids (``popgym-RepeatFirstEasy-v0``, ``popgym-RepeatPreviousEasy-v0``, ...) are gymnasium envs
with discrete or small Box observations, so the vector files play them as they are, through
``dqn_core.envs.classic.make_classic_env`` (gymnasium's one-hot flattening, ``EpisodeStats``).
RepeatFirstEasy shows one card's suit per step for 51 steps (a deck of 52) and pays +-1/51 for
naming the first card's suit: a policy that remembers scores 1.0, any memoryless one about -0.5.

The game keeps its deck in objects, not plain attributes, so a resumed run starts a new episode.
``popgym`` is the optional extra ``.[popgym]``; without it, any ``popgym-*`` id is one error line
naming it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from dqn_core.envs import Family, classic
from dqn_core.errors import UsageError

MISSING = 'POPGym is not installed; install it with: pip install -e ".[popgym]"'


def _register() -> None:
    try:
        import popgym  # noqa: F401  (registers the popgym-* ids)
    except ImportError:
        raise UsageError(MISSING) from None


def model_env(env_id: str, trained: dict[str, Any], network: dict[str, Any], seed: int | None = None,
              render_mode: str | None = None) -> gym.Env:
    """The env a model plays (``dqn_core.experiment.env_for_model``): the vector files' own."""
    return classic.model_env(env_id, trained, network, seed=seed, render_mode=render_mode)


FAMILY = Family("popgym", model_env, ids=r"^popgym-", register=_register, extras={"popgym": "popgym"},
                training_file="algos/dqn_cartpole.py", extra="popgym", engine="popgym")
