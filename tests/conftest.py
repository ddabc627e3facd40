"""Shared fixtures: the paper preset, its model and its default Newmark run, built once.

Compiled code goes to a cache inside pytest's own cache folder (unless ``KNEEDAE_CACHE_DIR`` is
set), so that the suite neither writes into the user's cache nor compiles again on every run;
on a fresh checkout the first run compiles each model structure once.
"""

import os

import pytest

import kneedae as kd

#: A first check of a fresh install (``pytest -m smoke``): the paper's numbers, the two kinds of integrator
#: agreeing, the energy balance, a fit recovering its truth, a static equilibrium, the command line and the README.
SMOKE = (
    "tests/model/test_baseline.py::test_the_stored_trajectories_are_reproduced[paper-generalized-alpha]",
    "tests/solvers/test_idas.py::test_agrees_with_newmark",
    "tests/solvers/test_solvers_common.py::test_energy_balance_without_friction[idas]",
    "tests/solvers/test_solvers_common.py::test_constraints_hold",
    "tests/fitting/test_fitting.py::test_recovers_four_stiffnesses_from_noiseless_forces",
    "tests/analysis/test_clinical.py::test_every_point_of_a_curve_is_an_equilibrium",
    "tests/model/test_muscles.py::test_generalized_alpha_and_idas_agree_on_a_contraction",
    "tests/cli/test_cli.py::test_simulate_writes_results_in_a_fresh_folder",
    "tests/cli/test_cli.py::test_bad_input_is_one_line",
    "tests/docs/test_docs.py::test_the_documents_quick_blocks_run[README.md]",
)


#: The longest tests of the whole suite (minutes on one core), started first: run last, one of them held the suite's
#: other process idle for minutes.
LONGEST = (
    "tests/docs/test_docs.py::test_every_block_of_the_documents_runs[docs/reliability.md]",
    "tests/docs/test_docs.py::test_every_block_of_the_documents_runs[docs/uncertainty.md]",
    "tests/cli/test_fuzz.py::test_five_hundred_and_fifty_fuzzed_cases",
    "tests/fitting/test_posterior.py::test_credible_intervals_cover_the_truth_and_agree_with_the_profile",
    "tests/docs/test_docs.py::test_every_block_of_the_documents_runs[docs/design.md]",
    "tests/analysis/test_design.py::test_the_worst_load_for_the_acl_is_confirmed_by_idas_and_beats_random_loads",
)


@pytest.hookimpl(tryfirst=True)  # the smoke marks before -m chooses by them
def pytest_collection_modifyitems(config, items):
    for item in items:
        if any(item.nodeid == name or item.nodeid.startswith(name + "[") for name in SMOKE):
            item.add_marker(pytest.mark.smoke)
    items.sort(key=lambda item: item.nodeid not in LONGEST)  # stable: the rest keep their order


QUICK_BLOCKS = "tests/docs/test_docs.py::test_the_documents_quick_blocks_run["
EVERY_BLOCK = "tests/docs/test_docs.py::test_every_block_of_the_documents_runs["


class QuickBlocksOnce:
    """A document's quick blocks are run once: where its every-block test is chosen too (the whole suite), that
    test runs them, and the quick-blocks test of the same document is deselected."""

    @pytest.hookimpl(trylast=True)  # after -m and -k have chosen
    def pytest_collection_modifyitems(self, config, items):
        every = {item.nodeid[len(EVERY_BLOCK):] for item in items if item.nodeid.startswith(EVERY_BLOCK)}
        twice = [item for item in items
                 if item.nodeid.startswith(QUICK_BLOCKS) and item.nodeid[len(QUICK_BLOCKS):] in every]
        if twice:
            config.hook.pytest_deselected(items=twice)
            items[:] = [item for item in items if item not in twice]


def pytest_configure(config):
    config.pluginmanager.register(QuickBlocksOnce(), "kneedae-quick-blocks-once")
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
