"""Shared test settings: small thread counts keep the suite predictable on 2 cores."""

import os
import tempfile

import pytest
import torch

# compiled inference graphs (depthstream.inference.backends) go to a throw-away cache, not ~/.cache
os.environ.setdefault("DEPTHSTREAM_CACHE", tempfile.mkdtemp(prefix="depthstream-test-cache-"))

# tests use tiny tensors: one thread is fastest for them, and keeps runs comparable
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
