"""
Test-session set-up. Under pytest-xdist (``make test`` runs two workers) each worker uses one torch thread: two
workers of two threads each would put four OpenMP threads on a 2-core machine, and spinning OpenMP threads that share
cores with other busy threads run several times slower (benchmarks/omp_wait_policy.py: 3.0 against 22.2 env steps/s
beside a busy process). The processes the tests start (the zoo command line) inherit one OpenMP thread too. Tests
that need a thread count set it themselves and restore it.
"""

import os
from collections.abc import Iterator

import pytest
import torch as th

if os.environ.get("PYTEST_XDIST_WORKER"):
    th.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _torch_threads(n: int) -> Iterator[None]:
    threads = th.get_num_threads()
    th.set_num_threads(n)
    yield
    th.set_num_threads(threads)


@pytest.fixture
def one_thread() -> Iterator[None]:
    """torch at one intra-op thread during the test (restored after)."""
    yield from _torch_threads(1)


@pytest.fixture
def two_threads() -> Iterator[None]:
    """torch at two intra-op threads during the test (restored after)."""
    yield from _torch_threads(2)
