"""Inference backends: the depth network run by PyTorch, ONNX Runtime or OpenVINO.

Every backend gives a *runner* called like the model,
``runner(image (B, 3, H, W), state=None) -> {"depth": (B, 1, H, W) float32, "state": ...}``,
so :class:`~depthstream.inference.predictor.DepthPredictor`, ``Streamer``, ``predict``,
``evaluate`` and the quickstart use whichever one is picked:

* ``"torch"``: :func:`depthstream.models.depth_net.optimize_for_inference` (channels_last,
  bf16 autocast on CPUs with native bf16, fp16 on CUDA); also gives ``"disp"``.
* ``"onnxruntime"``: the exported ONNX graph (:func:`~depthstream.inference.export.export_onnx`)
  on ONNX Runtime's CPU provider, fp32.
* ``"openvino"``: the same graph compiled by OpenVINO for the CPU as a static graph per input
  shape (:func:`static_openvino_model`), with
  ``INFERENCE_PRECISION_HINT=bf16`` on CPUs with native bf16 (AVX512-BF16 / AMX) and
  ``f32`` otherwise (``precision="fp32"`` forces f32).
* ``"auto"`` (the default): CUDA models → ``torch``; CPU models → ``openvino`` when it is
  installed, else ``torch`` (with one log line saying so).

A recurrent network's state travels as the graph's explicit ``state_in_i`` / ``state_out_i``
tensors (the export's convention); the runner starts a sequence from the bottleneck's own
initial state (zeros or the learnt ``h0``) when ``state`` is None and returns the new state
as a tuple of CPU tensors.

The ONNX file and OpenVINO's compiled blob are cached on disk under
``$DEPTHSTREAM_CACHE`` (default ``~/.cache/depthstream``) in ``compiled/<key>/``, the key
being a SHA-256 of the checkpoint file (or, for a model built in memory, of its structure
and every parameter and buffer), the input size and batch, the source of
``depthstream.models`` and the torch version (:func:`cache_key`); OpenVINO adds the
precision and its version to its own blob key. A changed checkpoint or code never reuses
a stale graph. The first call at a size exports (cache miss) or reads (cache hit) and compiles; its
cost is logged once (logger ``depthstream.inference``) and kept in
:attr:`GraphRunner.first_call_s`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import logging
import os
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

BACKENDS = ("auto", "torch", "onnxruntime", "openvino")
GRAPH_BACKENDS = ("onnxruntime", "openvino")
log = logging.getLogger("depthstream.inference")


def openvino_available() -> bool:
    """Whether OpenVINO and onnx (needed to write the exported graph) can be imported."""
    return all(importlib.util.find_spec(name) is not None for name in ("openvino", "onnx"))


def resolve_backend(backend: str, device: torch.device | str) -> str:
    """The concrete backend ``backend`` means on ``device`` (``"auto"`` rule in the module docstring).

    Raises:
        ValueError: an unknown backend, or a graph backend asked for on a CUDA device, or
            one that is not installed.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}.")
    device = torch.device(device)
    if backend == "auto":
        if device.type != "cpu":
            return "torch"
        if openvino_available():
            return "openvino"
        log.warning("OpenVINO is not installed: inference runs on the torch backend (pip install openvino).")
        return "torch"
    if backend in GRAPH_BACKENDS:
        if device.type != "cpu":
            raise ValueError(f"backend '{backend}' runs on the CPU; this model is on {device} (use --backend torch).")
        module = "openvino" if backend == "openvino" else "onnxruntime"
        if importlib.util.find_spec(module) is None or importlib.util.find_spec("onnx") is None:
            raise ValueError(f"backend '{backend}' needs the '{module}' and 'onnx' packages (pip install {module} onnx).")
    return backend


def openvino_precision(precision: str) -> str:
    """OpenVINO's ``INFERENCE_PRECISION_HINT`` for a depthstream precision name.

    ``"auto"`` → ``"bf16"`` on CPUs with native bf16 (the same check as the torch path,
    :func:`~depthstream.models.depth_net.cpu_has_fast_bf16`), else ``"f32"``; ``"bf16"``
    / ``"fp32"`` → ``"bf16"`` / ``"f32"``.
    """
    from depthstream.models.depth_net import cpu_has_fast_bf16

    if precision == "auto":
        return "bf16" if cpu_has_fast_bf16() else "f32"
    table = {"bf16": "bf16", "fp32": "f32", "eager": "f32"}
    if precision not in table:
        raise ValueError(f"the openvino backend runs precision auto, bf16 or fp32, got {precision!r}.")
    return table[precision]


# ------------------------------------------------------------------------------- cache


def cache_root() -> Path:
    """``$DEPTHSTREAM_CACHE`` or ``~/.cache/depthstream``."""
    return Path(os.environ.get("DEPTHSTREAM_CACHE") or Path.home() / ".cache" / "depthstream")


def _code_fingerprint() -> bytes:
    """SHA-256 of the source of ``depthstream.models`` and the exporter (what the graph is traced from)."""
    import depthstream.models as models_pkg

    digest = hashlib.sha256()
    root = Path(models_pkg.__file__).parent
    files = sorted(root.rglob("*.py")) + [Path(__file__).with_name("export.py")]
    for file in files:
        digest.update(file.name.encode())
        digest.update(file.read_bytes())
    return digest.digest()


def _plain(value: Any) -> bool:
    """Whether ``value`` is configuration data whose ``repr`` is stable across processes."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return True
    if isinstance(value, (tuple, list)):
        return all(_plain(v) for v in value)
    if isinstance(value, dict):
        return all(_plain(k) and _plain(v) for k, v in value.items())
    return dataclasses.is_dataclass(value) and not isinstance(value, type)


def model_fingerprint(model: nn.Module) -> str:
    """SHA-256 (hex) of a network's content: its structure, every module's plain attributes
    (widths, depth bounds, modes, configs: whatever ``forward`` may read besides tensors),
    and every parameter and buffer."""
    digest = hashlib.sha256(repr(model).encode())
    for prefix, module in model.named_modules():
        attributes = sorted((k, repr(v)) for k, v in vars(module).items() if not k.startswith("_") and _plain(v))
        digest.update(f"{prefix}:{type(module).__qualname__}:{attributes}".encode())
    for name, tensor in model.state_dict().items():
        t = tensor.detach().to("cpu", torch.float32).contiguous()
        digest.update(f"{name}:{tuple(t.shape)}".encode())
        digest.update(t.numpy().tobytes())
    return digest.hexdigest()


def cache_key(fingerprint: str, shape: Sequence[int]) -> str:
    """The cache folder name of one exported graph: the content hash, ``(batch, height, width)``,
    the source of the model code and the torch version.

    Both graph backends read the one ONNX file of a folder; OpenVINO keeps its compiled
    blobs in ``<folder>/openvino``, keyed by OpenVINO itself on the graph, the precision
    hint and its own version.
    """
    text = "|".join([fingerprint, "x".join(str(int(s)) for s in shape), _code_fingerprint().hex(), torch.__version__])
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def cached_onnx(model: nn.Module, folder: Path, height: int, width: int, batch: int) -> tuple[Path, bool]:
    """``folder/model.onnx`` for ``model`` at ``(batch, 3, height, width)``, exported unless present.

    Written to a temporary name and renamed, so concurrent processes never read half a file.

    Returns:
        the path and whether it was already cached.
    """
    from depthstream.inference.export import export_onnx

    path = folder / "model.onnx"
    if path.is_file():
        return path, True
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # tracer / constant-folding chatter of the exporter
            written = export_onnx(model, Path(tmp) / "model.onnx", height, width, batch=batch)
        os.replace(written, path)
    return path, False


# ------------------------------------------------------------------------------- sessions


def static_openvino_model(core: Any, path: Path, batch: int) -> Any:
    """The ONNX graph at ``path`` read by OpenVINO with its dynamic batch fixed to ``batch``.

    The exported graph has a dynamic batch axis; a runner compiles one graph per input
    shape anyway, and with every shape static OpenVINO folds the shape arithmetic once and
    picks its static kernels, instead of re-inferring shapes at every node of every call
    (measured: about 10 % of a frame for the baseline and the recurrent networks alike,
    ``benchmarks/recurrent_speed.py``). The numbers are the same.
    """
    model = core.read_model(str(path))
    model.reshape({
        port.get_any_name(): [batch if dim.is_dynamic else dim.get_length() for dim in port.get_partial_shape()]
        for port in model.inputs
    })
    return model


class _OpenVINOSession:
    """One compiled OpenVINO model at a static shape: ``run(feeds) -> [depth, state_out_0, ...]`` (numpy)."""

    def __init__(self, path: Path, precision: str, threads: int, batch: int = 1, profile: bool = False):
        import openvino as ov

        core = ov.Core()
        core.set_property({"CACHE_DIR": str(path.parent / "openvino")})
        config = {
            "INFERENCE_PRECISION_HINT": precision,
            "PERFORMANCE_HINT": "LATENCY",
            "INFERENCE_NUM_THREADS": int(threads),
        }
        if profile:
            config["PERF_COUNT"] = True
        self.compiled = core.compile_model(static_openvino_model(core, path, batch), "CPU", config)
        self.request = self.compiled.create_infer_request()
        self.outputs = [self.compiled.output(i) for i in range(len(self.compiled.outputs))]

    def run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        result = self.request.infer(feeds, share_inputs=True, share_outputs=False)
        return [result[o] for o in self.outputs]


class _OnnxRuntimeSession:
    """One ONNX Runtime CPU session: ``run(feeds) -> [depth, state_out_0, ...]`` (numpy)."""

    def __init__(self, path: Path, threads: int):
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = int(threads)
        options.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])

    def run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        return self.session.run(None, feeds)


def _as_feed(t: Tensor | np.ndarray) -> np.ndarray:
    if isinstance(t, np.ndarray):
        return np.ascontiguousarray(t, dtype=np.float32)
    return np.ascontiguousarray(t.detach().to("cpu", torch.float32).numpy())


class GraphRunner:
    """A depth network run from its exported ONNX graph by ONNX Runtime or OpenVINO.

    Called like the model: ``runner(image (B, 3, H, W), state=None) -> {"depth": (B, 1, H, W)
    float32 tensor, "state": tuple of tensors or None}`` (no ``"disp"``: stereo networks run
    on the torch backend). One graph is exported and compiled per input shape, on first use
    (module docstring: cache, first-call cost).

    Args:
        model: the network (left unchanged; it computes the initial state of a sequence).
        backend: ``"openvino"`` or ``"onnxruntime"``.
        precision: ``"auto"``, ``"bf16"`` or ``"fp32"`` (ONNX Runtime: fp32 only).
        threads: intra-op threads; default ``torch.get_num_threads()``.
        fingerprint: the content hash of the model (default :func:`model_fingerprint`).
        profile: OpenVINO only: compile with per-node timing (``PERF_COUNT``), read by
            :meth:`profile_ms` (for benchmarks; it slows every call a little).
    """

    def __init__(self, model: nn.Module, backend: str = "openvino", precision: str = "auto",
                 threads: int | None = None, fingerprint: str | None = None, profile: bool = False):
        if backend not in GRAPH_BACKENDS:
            raise ValueError(f"GraphRunner backend must be one of {', '.join(GRAPH_BACKENDS)}, got {backend!r}.")
        if backend == "onnxruntime" and precision not in ("auto", "fp32", "eager"):
            raise ValueError(f"the onnxruntime backend runs fp32 only, got precision {precision!r}.")
        self.model = model.eval()
        self.backend = backend
        self.precision = openvino_precision(precision) if backend == "openvino" else "f32"
        self.mode = f"{backend} {self.precision}"
        self.threads = int(threads or torch.get_num_threads())
        self.fingerprint = fingerprint
        self.profile = bool(profile) and backend == "openvino"
        self.stateful = bool(getattr(getattr(model, "bottleneck", None), "stateful", False))
        self.device = torch.device("cpu")
        self.first_call_s: dict[tuple[int, int, int], float] = {}
        self._sessions: dict[tuple[int, int, int], Any] = {}
        self._initial: dict[tuple[int, int, int], list[np.ndarray]] = {}

    def _session(self, shape: tuple[int, int, int]) -> Any:
        """The compiled graph for ``(batch, height, width)``: exported or read from the cache, compiled once."""
        if shape in self._sessions:
            return self._sessions[shape]
        from depthstream.inference.export import initial_state_feeds

        start = time.perf_counter()
        if self.fingerprint is None:
            self.fingerprint = model_fingerprint(self.model)
        key = cache_key(self.fingerprint, shape)
        folder = cache_root() / "compiled" / key
        path, hit = cached_onnx(self.model, folder, shape[1], shape[2], shape[0])
        exported = time.perf_counter()
        if self.backend == "openvino":
            session: Any = _OpenVINOSession(path, self.precision, self.threads, shape[0], self.profile)
        else:
            session = _OnnxRuntimeSession(path, self.threads)
        self._initial[shape] = list(initial_state_feeds(self.model, *shape).values())  # state_in_0, 1, ...
        self._sessions[shape] = session
        total = time.perf_counter() - start
        self.first_call_s[shape] = total
        log.info(
            "%s: graph for %dx3x%dx%d ready in %.1f s (%s %.1f s, compile %.1f s) in %s",
            self.mode, shape[0], shape[1], shape[2], total,
            "cached graph read" if hit else "export", exported - start, total - (exported - start), folder,
        )
        return session

    def __call__(self, image: Tensor, state: Any = None) -> dict[str, Any]:
        """Depth (and the next state) of ``image`` ``(B, 3, H, W)`` in [0, 1] given ``state``."""
        shape = (int(image.shape[0]), int(image.shape[-2]), int(image.shape[-1]))
        session = self._session(shape)
        feeds = {"image": _as_feed(image)}
        states = self._initial[shape] if state is None else [_as_feed(s) for s in state]
        if len(states) != len(self._initial[shape]):
            raise ValueError(
                f"recurrent state must be a tuple of {len(self._initial[shape])} tensors, got {len(states)}."
            )
        feeds.update({f"state_in_{i}": s for i, s in enumerate(states)})
        outputs = session.run(feeds)
        new_state = tuple(torch.from_numpy(o) for o in outputs[1:]) if self.stateful else None
        return {"depth": torch.from_numpy(outputs[0]), "state": new_state}

    def profile_ms(self, image_shape: Sequence[int]) -> dict[str, tuple[str, float]]:
        """OpenVINO's per-node profile of the last call at ``image_shape`` ``(B, 3, H, W)``:
        ``{node name: (node type / kernel, ms)}`` (needs ``profile=True``)."""
        if not self.profile:
            raise ValueError("profile_ms needs a GraphRunner built with profile=True on the openvino backend.")
        session = self._sessions[(int(image_shape[0]), int(image_shape[-2]), int(image_shape[-1]))]
        return {
            info.node_name: (f"{info.node_type}/{info.exec_type}", info.real_time.total_seconds() * 1e3)
            for info in session.request.get_profiling_info()
        }

    def __repr__(self) -> str:
        return f"GraphRunner(backend={self.backend!r}, precision={self.precision!r}, threads={self.threads})"


def make_runner(model: nn.Module, backend: str = "auto", precision: str = "auto",
                fingerprint: str | None = None) -> Any:
    """The runner of ``model`` on ``backend`` (module docstring), called like the model.

    ``torch`` returns :func:`~depthstream.models.depth_net.optimize_for_inference`'s runner
    (it converts ``model`` to channels_last in place); the graph backends a
    :class:`GraphRunner`, which leaves ``model`` as it is.
    """
    from depthstream.models.depth_net import _device_of, optimize_for_inference

    chosen = resolve_backend(backend, _device_of(model))
    if chosen == "torch":
        return optimize_for_inference(model, precision)
    return GraphRunner(model, chosen, precision, fingerprint=fingerprint)
