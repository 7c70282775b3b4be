"""One torch thread: these models are tiny, and on a shared 2-core box two OpenMP threads spin against each other."""

import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def one_torch_thread():
    torch.set_num_threads(1)
