"""Replay memory: what the agent has seen, stored once, sampled as the TD step needs it.

- ``buffers``     -- ``ReplayBuffer`` (vector observations), ``FrameReplayBuffer`` (each 84x84 frame
  once, stacks rebuilt at sample time), n-step windows built at sample time, the memory check.
- ``prioritized`` -- proportional prioritized replay (Schaul et al. 2016) on either buffer.
- ``sum_tree``    -- ``SumTree``: the sums and minimums of priorities that prioritized replay samples from.
- ``sequences``   -- ``SequenceReplayBuffer``: windows of consecutive steps, with burn-in, for recurrent networks.

Every buffer checkpoints through ``state_dict()`` / ``load_state_dict()``, compressed
(``dqn_core.checkpoint.pack``), and resumes bit for bit.
"""
