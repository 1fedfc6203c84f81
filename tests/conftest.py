"""Shared fixtures."""

import pytest

from robot import load_robot


@pytest.fixture(scope="session")
def robot():
    return load_robot("phantomx")
