"""Checkpoints: atomic writes, safe loads, and the RNG state needed for exact resumption.

A checkpoint is a plain dict of tensors, numbers, strings and lists, saved with
``torch.save`` and read back with ``weights_only=True`` (no pickled code runs on load).
It is written to ``<name>.tmp`` and renamed over ``<name>``, so a run killed while
writing leaves the previous checkpoint intact.
"""

from __future__ import annotations

import os
import pickle
import random
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch


class CheckpointError(ValueError):
    """A checkpoint file is missing or unreadable; the message names it."""


def save_checkpoint(payload: dict[str, Any], path: str | Path) -> Path:
    """Write ``payload`` to ``path`` atomically (temp file + fsync + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as handle:
        torch.save(payload, handle)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint` without executing pickled code."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint '{path}' does not exist.")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        raise CheckpointError(_refusal(path, str(err))) from None
    except Exception as err:  # noqa: BLE001 - any failure means the file is unusable
        raise CheckpointError(f"checkpoint '{path}' could not be read ({type(err).__name__}: {err}).") from None


def _refusal(path: Path, reason: str) -> str:
    """One sentence for a file that ``weights_only`` loading refused.

    torch's own message advises retrying with ``weights_only=False``, which would run the
    pickled code; this one names the object instead and does not pass that advice on.
    """
    found = re.search(r"GLOBAL ([\w.]+)", reason)
    what = f"the executable object '{found.group(1)}'" if found else "executable objects"
    return (
        f"checkpoint '{path}' contains {what} (pickled code, not only tensors and numbers) "
        "and will not be loaded; depthstream loads weights only."
    )


def rng_state() -> dict[str, Any]:
    """The state of every random generator that training touches (python, numpy, torch)."""
    np_state = np.random.get_state()
    state = {
        "python": list(random.getstate()[1]),
        "python_gauss": random.getstate()[2],
        "numpy_keys": torch.from_numpy(np_state[1].astype(np.int64)),
        "numpy_pos": int(np_state[2]),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore generators saved by :func:`rng_state`."""
    random.setstate((3, tuple(int(x) for x in state["python"]), state["python_gauss"]))
    keys = state["numpy_keys"].numpy().astype(np.uint32)
    np.random.set_state(("MT19937", keys, int(state["numpy_pos"]), 0, 0.0))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch (all devices)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)
