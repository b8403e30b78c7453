"""dqn_core: the small, readable parts a DQN training file is made of.

One idea per module:

- ``networks``   -- Q-networks: an MLP, the Nature CNN, and a dueling head option.
- ``buffers``    -- replay buffers: ``ReplayBuffer`` for vectors, ``FrameReplayBuffer`` for
  Atari frames (each frame stored once, stacks rebuilt at sample time).
- ``atari``      -- hand-written Atari wrappers and ``make_atari_env``.
- ``envs``       -- ``make_classic_env`` and the checks that an env suits DQN.
- ``td``         -- TD targets (DQN and Double DQN) and the loss.
- ``schedules``  -- the linear epsilon schedule.
- ``evaluation`` -- greedy evaluation over full games.
- ``experiment`` -- periodic evaluation, checkpoints, best model and exact resume around the loop.
- ``checkpoint`` -- atomic, pickle-free checkpoint files.
- ``env_state``  -- snapshot and restore of an env's exact state (ALE included).
- ``run``        -- argument parsing and checks, device, seeding, run folder, logging.
- ``errors``     -- the errors that print one line instead of a traceback.
"""

__version__ = "0.1.0"
