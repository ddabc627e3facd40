"""Shared fixtures: the paper preset, its model and its default Newmark run, built once."""

import pytest

import kneedae as kd


@pytest.fixture(scope="session")
def paper() -> kd.Parameters:
    return kd.preset("paper")


@pytest.fixture(scope="session")
def model(paper) -> kd.KneeModel:
    return kd.get_model(paper)


@pytest.fixture(scope="session")
def default_run(paper) -> kd.Solution:
    return kd.simulate(paper)
