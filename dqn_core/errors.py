"""The errors a training file turns into one line instead of a traceback.

``dqn_core.run.parse_args`` installs a hook so that, uncaught, each prints ``error: <message>``
and exits: ``UsageError`` and ``CheckpointError`` with code 2 (bad input: a flag value, an env id,
a checkpoint file), ``TrainingDiverged`` with code 3.
"""


class UsageError(ValueError):
    """Bad input; the message is one line naming the fix."""


class CheckpointError(RuntimeError):
    """A checkpoint could not be written or read; the message names the file."""


class TrainingDiverged(RuntimeError):
    """The TD loss or the Q-values became NaN or infinite; a checkpoint marked as such was saved."""
