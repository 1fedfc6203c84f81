"""Shared fixtures, and the test tiers.

Two tiers, by marker (pyproject.toml): `make check` runs every test not marked `slow` (pure
units, properties, services on the in-memory bus, in-process walks of a few seconds), `make
test` runs them all. A test that starts a process (a service, the CLI, a Dask cluster,
git) or walks for more than a few seconds is `slow`; an unmarked one that starts a process
fails, so the fast tier stays fast by rule, not by habit."""

import multiprocessing.process
import subprocess

import mujoco  # noqa: F401 - its first import starts a process (glfw's version check): here, before any guard
import matplotlib.font_manager  # noqa: F401 - on a fresh machine it builds its font cache by running fc-list
import pytest
from hypothesis import settings

from robot import load_robot


# make check (--hypothesis-profile=check): a fifth of the examples per property; make test
# runs hypothesis's own default, 100 (tests/test_fuzz.py scales its own by the same).
settings.register_profile("check", max_examples=20)


@pytest.fixture(scope="session")
def robot():
    return load_robot("phantomx")


def _refuse(what: str):
    def refuse(*args, **kwargs):
        raise AssertionError(f"a test of the fast tier started {what}: mark it @pytest.mark.slow")
    return refuse


@pytest.fixture(autouse=True)
def _fast_tier_starts_no_process(request, monkeypatch):
    if request.node.get_closest_marker("slow") is None:
        monkeypatch.setattr(subprocess.Popen, "__init__", _refuse("a process"))
        monkeypatch.setattr(multiprocessing.process.BaseProcess, "start", _refuse("a worker process"))
