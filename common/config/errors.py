"""The error root for bad input and the exit status of every ``teleop`` command.

Every error a user can cause with a value (a config key, a ``--set``, a spec built from them, a
command-line option, an endpoint) is a :class:`ConfigError`: the commands print its message as
one line on stderr and exit with :attr:`ExitCode.BAD_INPUT`.
"""

from __future__ import annotations

from enum import IntEnum


class ConfigError(ValueError):
    """A value outside its allowed range, an unknown name, or a scenario that is missing.

    The message names the key (or field) and the allowed range or choices.
    """


class ExitCode(IntEnum):
    """Exit status of the ``teleop`` commands (the README's table lists the same)."""

    OK = 0  # done; for a run: done and stable
    UNSTABLE = 1  # a run was detected unstable (the summary says why); a sweep had failed points
    BAD_INPUT = 2  # bad configuration, scenario, option or network setting (one line on stderr)
    NO_PEER = (
        3  # nothing to talk to (teleop engage found no node listening; a node's peer never came)
    )
    ABORTED = 4  # a distributed run aborted: a process died (the summary names it)
    UNDETERMINED = 5  # a run too short to tell stable from unstable (the summary says why)
    DISK_FULL = 6  # the disk filled up: one line names where; the summary is written if it fits
    INTERRUPTED = 130  # stopped by Ctrl-C before the end
