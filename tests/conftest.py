"""Shared test settings: small thread counts keep the suite predictable on 2 cores."""

import atexit
import os
import shutil
import tempfile

import pytest
import torch

# compiled inference graphs (depthstream.inference.backends) go to a throw-away cache, not ~/.cache
if "DEPTHSTREAM_CACHE" not in os.environ:
    os.environ["DEPTHSTREAM_CACHE"] = tempfile.mkdtemp(prefix="depthstream-test-cache-")
    atexit.register(shutil.rmtree, os.environ["DEPTHSTREAM_CACHE"], ignore_errors=True)

# tests use tiny tensors: one thread is fastest for them, and keeps runs comparable
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
