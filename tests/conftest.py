"""Shared fixtures: the paper preset, its model and its default Newmark run, built once.

Compiled code goes to a cache inside pytest's own cache folder (unless ``KNEEDAE_CACHE_DIR`` is
set), so that the suite neither writes into the user's cache nor compiles again on every run;
on a fresh checkout the first run compiles each model structure once.
"""

import os

import pytest

import kneedae as kd


def pytest_configure(config):
    if not os.environ.get("KNEEDAE_CACHE_DIR") and getattr(config, "cache", None) is not None:
        os.environ["KNEEDAE_CACHE_DIR"] = str(config.cache.mkdir("kneedae-compiled"))


@pytest.fixture(scope="session")
def paper() -> kd.Parameters:
    return kd.preset("paper")


@pytest.fixture(scope="session")
def model(paper) -> kd.KneeModel:
    return kd.get_model(paper)


@pytest.fixture(scope="session")
def default_run(paper) -> kd.Solution:
    return kd.simulate(paper)
