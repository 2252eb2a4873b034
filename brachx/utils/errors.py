"""The exceptions that mean "bad input", and how a command line reports them (one line).

* :class:`InputError`: a config value, flag or path is invalid; raised before anything runs.
* :class:`CheckpointError`: a checkpoint (grasp regressor, GAIL policy) is missing,
  incomplete or incompatible; the message names the path.

Both carry one-line messages; :func:`one_line` folds any exception's message to one line.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad user input (config value, flag, path); the message is one line naming it."""


class CheckpointError(RuntimeError):
    """A checkpoint is missing, incomplete or incompatible (one-line message naming it)."""


def one_line(err: BaseException | str) -> str:
    """The message of ``err`` on one line (whitespace collapsed), or its type name."""
    text = " ".join(str(err).split())
    if isinstance(err, KeyError) and len(text) > 1 and text[0] == text[-1] in "'\"":
        text = text[1:-1]  # KeyError quotes its argument
    return text or type(err).__name__
