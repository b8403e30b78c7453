"""Exploration schedules.

``linear_schedule(start_e, end_e, duration, t)`` goes linearly from ``start_e`` at ``t = 0`` to
``end_e`` at ``t = duration`` and stays at ``end_e`` afterwards. DQN files call it with
``duration = exploration_fraction * total_timesteps``.
"""

from __future__ import annotations


def linear_schedule(start_e: float, end_e: float, duration: float, t: int) -> float:
    if duration <= 0:
        return end_e
    slope = (end_e - start_e) / duration
    return max(slope * t + start_e, end_e) if end_e <= start_e else min(slope * t + start_e, end_e)
