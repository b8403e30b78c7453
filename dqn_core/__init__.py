"""dqn_core: the small, readable parts a DQN training file is made of.

One idea per module:

- ``networks``  -- Q-networks: an MLP, the Nature CNN, and a dueling head option.
- ``buffers``   -- replay buffers: ``ReplayBuffer`` for vectors, ``FrameReplayBuffer`` for
  Atari frames (each frame stored once, stacks rebuilt at sample time).
- ``atari``     -- hand-written Atari wrappers and ``make_atari_env``.
- ``td``        -- TD targets (DQN and Double DQN) and the loss.
- ``schedules`` -- the linear epsilon schedule.
"""

__version__ = "0.1.0"
