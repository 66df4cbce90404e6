"""Shared test fixtures.

Under pytest-xdist (``make test`` runs two workers on the two cores), each
worker's OpenMP runs on one thread unless ``OMP_NUM_THREADS`` is set: two
workers of two threads each on two cores would oversubscribe them.  The
tests that check that the thread count changes nothing set the count
themselves (`refsolver.set_threads`).  This is read when the C library
loads, so it is set here, before any test module imports refsolver.
"""
import os

if os.environ.get("PYTEST_XDIST_WORKER") and "OMP_NUM_THREADS" not in os.environ:
    os.environ["OMP_NUM_THREADS"] = "1"

#: The files that take longest (solver runs, whole pipelines, the demo), run
#: first so that the two xdist workers finish together instead of one
#: working through them alone at the end (``--dist loadfile`` hands out files
#: in collection order).  Longest first, measured on 2 cores.
HEAVY_FIRST = ("test_demo.py", "test_reconstruct_solver.py", "test_validation.py",
               "test_pipeline_ch7.py", "test_trace_cli.py", "test_problems.py",
               "test_tracing_identity.py", "test_simulate_resume.py", "test_pipeline.py",
               "test_tracing.py", "test_associations.py", "test_faults.py")


def pytest_collection_modifyitems(session, config, items):
    """Put the `HEAVY_FIRST` files first, keeping the order within each file."""
    rank = {name: k for k, name in enumerate(HEAVY_FIRST)}
    order = {id(item): k for k, item in enumerate(items)}
    items.sort(key=lambda it: (rank.get(os.path.basename(str(it.fspath)), len(rank)),
                               order[id(it)]))

import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED_DATA = os.path.join(os.path.dirname(REPO), "shared", "data")
TEST_DATA = os.path.join(REPO, "tests", "data")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
