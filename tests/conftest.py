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

import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED_DATA = os.path.join(os.path.dirname(REPO), "shared", "data")
TEST_DATA = os.path.join(REPO, "tests", "data")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
