"""``UsageError``: bad input from the command line (a flag value, an env id, a checkpoint).

Its message is one line that says what to change. ``dqn_core.run.parse_args`` makes an uncaught
``UsageError`` print ``error: <message>`` and exit with code 2 instead of a traceback.
"""


class UsageError(ValueError):
    """Bad input; the message is one line naming the fix."""
