"""Errors every command reports the same way (blindhex.cli._guarded): a resource that is not
there. Imported by the modules that open one: the zenoh seam and the serial port."""


class Unreachable(ConnectionError):
    """A resource the command was pointed at cannot be reached or opened: a zenoh endpoint
    with nothing listening, a serial port that is not there. Bad input (exit 2), not a
    failure mid-run; the message names the resource and what to try."""
