"""Errors every command reports the same way (blindhex.cli._guarded): a resource that is not
there, or a part of the software that is not installed. Imported by the modules that open
a resource (the zenoh seam, the serial port) and by the commands that need an extra."""

from __future__ import annotations

import importlib.util


class Unreachable(ConnectionError):
    """A resource the command was pointed at cannot be reached or opened: a zenoh endpoint
    with nothing listening, a serial port that is not there. Bad input (exit 2), not a
    failure mid-run; the message names the resource and what to try."""


# The optional packages, each with the extra of pyproject.toml that installs it and what it
# is for. The core install (the robot computer's) has none of them.
EXTRAS: dict[str, tuple[str, str]] = {
    "mujoco": ("sim", "MuJoCo, for the simulated robot"),
    "rerun": ("viewer", "Rerun, for the viewer and .rrd files"),
    "matplotlib": ("viewer", "matplotlib, for the figures"),
    "dask": ("cluster", "Dask, for walks on a cluster"),
    "distributed": ("cluster", "Dask, for walks on a cluster"),
    "psutil": ("bench", "psutil, for the benchmarks' CPU figures"),
}


class MissingExtra(Exception):
    """An optional package this command needs is not installed (exit 2): the message names
    the extra that brings it."""

    def __init__(self, module: str, hint: str = "") -> None:
        extra, what = EXTRAS[module]
        self.module, self.extra = module, extra
        super().__init__(f"{hint or 'this'} needs {what}, which is not installed: add the {extra} extra "
                         f"(pip install -e '.[{extra}]' in a clone of blindhex)")


def missing_extra(e: ModuleNotFoundError) -> MissingExtra | None:
    """The MissingExtra an import failure means, if the module is one an extra installs
    (None: some other module, which is a bug, not a missing extra)."""
    root = (e.name or "").split(".")[0]
    return MissingExtra(root) if root in EXTRAS else None


def require(*modules: str, hint: str = "") -> None:
    """MissingExtra for the first of these optional packages that is not installed: for a
    command that starts children or threads, to say so before anything starts. `hint`
    names what needs it (default "this")."""
    for m in modules:
        if importlib.util.find_spec(m) is None:
            raise MissingExtra(m, hint)
