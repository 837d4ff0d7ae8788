"""Shared test settings: small thread counts keep the suite predictable on 2 cores."""

import pytest
import torch

# tests use tiny tensors: one thread is fastest for them, and keeps runs comparable
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
