"""dqn_core: the small, readable parts a DQN training file is made of.

The algorithm's pieces:

- ``networks``    -- Q-networks: plain MLP and CNNs (dueling optional), their Rainbow versions, the DRQN LSTM.
- ``td``          -- TD targets (DQN, Double DQN, C51's projection) and the losses.
- ``schedules``   -- the linear epsilon schedule.

The replay buffers, in ``replay`` (its docstring lists them): uniform (vectors, frames stored once,
n-step windows), prioritized with its sum tree, and sequences for recurrent networks.

The env families, one module each, behind one registry: ``envs`` (its docstring lists them).

The harness:

- ``experiment``  -- periodic evaluation, checkpoints, best model and exact resume around the loop.
- ``monitors``    -- instruments read during training: dead ReLU units, Adam's epsilon-bound steps, PER weights.
- ``evaluation``  -- greedy evaluation over full games.
- ``checkpoint``  -- atomic, pickle-free checkpoint files, compressed arrays.
- ``env_state``   -- snapshot and restore of an env's exact state, for resume.
- ``run``         -- argument parsing and checks, device, seeding, run folder, logging.
- ``errors``      -- the errors that print one line instead of a traceback.
"""

__version__ = "0.1.0"
