"""The replay's own error: why it could not run or go on."""


class ReplayError(RuntimeError):
    """The replay could not run (graph did not start, inputs never discovered)."""
