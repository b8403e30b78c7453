"""List the env ids the training files accept, family by family (``dqn_core.envs.families()``).

    python scripts/list_envs.py                    # every family's ids
    python scripts/list_envs.py --grep pong        # only those containing "pong" (any case)
    python scripts/list_envs.py --family minatar   # one family's ids

Each family's ids follow a line naming its training file. A family whose engine is not installed
is one line naming the extra that installs it (``pip install -e ".[<extra>]"``).
"""

from __future__ import annotations

from dataclasses import dataclass

from dqn_core.envs import families
from dqn_core.errors import UsageError
from dqn_core.run import parse_args


@dataclass
class Args:
    grep: str = ""
    """only print ids that contain this text (case-insensitive)"""
    family: str = "all"
    """all, or one family's name (atari, classic, minatar, ...: the modules of dqn_core/envs/)"""


def listing(grep: str = "", family: str = "all") -> list[str]:
    """The lines to print: per family, a comment line and its matching ids; a count last."""
    chosen = [f for f in families() if family in ("all", f.name)]
    if not chosen:
        raise UsageError(f"--family {family!r} is not a family; use all or one of "
                         f"{', '.join(f.name for f in families())}")
    lines, count = [], 0
    for fam in chosen:
        extra = fam.missing_extra()
        if extra is not None:
            lines.append(f'# {fam.name}: not installed; pip install -e ".[{extra}]" to list its ids')
            continue
        ids = [i for i in fam.offered_ids() if grep.lower() in i.lower()]
        if ids:
            lines.append(f"# {fam.name}: {len(ids)} ids for {fam.training_file or 'the training files'} --env-id")
            lines.extend(ids)
            count += len(ids)
    lines.append(f"# {count} ids")
    return lines


if __name__ == "__main__":
    args = parse_args(Args)
    print("\n".join(listing(args.grep, args.family)))
