"""Fixtures shared across the test packages; helper modules live in ``tests/support/``."""

import pytest
import torch


@pytest.fixture(scope="module")
def one_thread():
    """Tiny networks run much faster on one torch thread on a shared machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
