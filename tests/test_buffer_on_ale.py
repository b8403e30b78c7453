"""The FrameReplayBuffer rebuilds exactly the stacks a real Atari agent saw."""

from __future__ import annotations

import numpy as np
import pytest

from dqn_core.envs.atari import make_atari_env
from dqn_core.replay.buffers import FrameReplayBuffer


@pytest.mark.parametrize("env_id", ["PongNoFrameskip-v4", "BreakoutNoFrameskip-v4"])
def test_rebuilt_stacks_equal_what_the_agent_acted_on(env_id):
    env = make_atari_env(env_id, seed=0)
    rng = np.random.default_rng(0)
    seen_obs, seen_next = [], []
    buffer = FrameReplayBuffer(4000, stack=4)
    obs, _ = env.reset(seed=0)
    games = 0
    while games < 1 and len(seen_obs) < 4000:
        action = int(rng.integers(env.action_space.n))
        next_obs, reward, terminated, truncated, info = env.step(action)
        buffer.add(obs, next_obs, action, reward, terminated, truncated)
        seen_obs.append(obs)
        seen_next.append(next_obs)
        obs = next_obs
        games += "episode" in info
        if terminated or truncated:  # Breakout: a life loss starts a new stack
            obs, _ = env.reset()
    n = len(seen_obs)
    assert games == 1 and len(buffer) == n  # one whole game, nothing dropped
    batch = buffer.get(np.arange(n))
    assert np.array_equal(batch.obs.numpy(), np.stack(seen_obs))
    assert np.array_equal(batch.next_obs.numpy(), np.stack(seen_next))
    env.close()
