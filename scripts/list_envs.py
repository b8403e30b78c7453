"""List the installed Atari env ids that dqn_atari.py accepts.

    python scripts/list_envs.py               # all *NoFrameskip-v4 and ALE/*-v5 ids
    python scripts/list_envs.py --grep pong   # only those containing "pong" (any case)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import tyro

from dqn_core.envs.atari import list_atari_env_ids


@dataclass
class Args:
    grep: str = ""
    """only print ids that contain this text (case-insensitive)"""
    family: Literal["all", "v4", "v5"] = "all"
    """all, v4 (the *NoFrameskip-v4 ids) or v5 (the ALE/*-v5 ids)"""


if __name__ == "__main__":
    args = tyro.cli(Args)
    ids = [i for i in list_atari_env_ids() if args.grep.lower() in i.lower()]
    if args.family == "v4":
        ids = [i for i in ids if i.endswith("NoFrameskip-v4")]
    elif args.family == "v5":
        ids = [i for i in ids if i.startswith("ALE/")]
    print("\n".join(ids))
    print(f"# {len(ids)} ids; pass one to algos/dqn_atari.py --env-id")
