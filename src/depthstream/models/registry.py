"""Name → constructor tables, so configs can name each part of a network.

Modules register their builders with the decorators below; :func:`import_builtin_parts`
imports every built-in module once so that all names are known. A builder is a callable
that returns an ``nn.Module``; its keyword arguments come from the config
(``model.bottleneck_args``, ``model.decoder_args``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from torch import nn

ENCODERS: dict[str, Callable[..., nn.Module]] = {}
BOTTLENECKS: dict[str, Callable[..., nn.Module]] = {}
DECODERS: dict[str, Callable[..., nn.Module]] = {}

# Modules whose import registers built-in parts. Listed here, not discovered, so that the
# set of names a config may use is explicit.
_BUILTIN_MODULES = (
    "depthstream.models.encoders",
    "depthstream.models.stereo_encoders",
    "depthstream.models.endo_depth",
    "depthstream.models.decoders",
    "depthstream.models.bottlenecks.identity",
    "depthstream.models.bottlenecks.aspp",
    "depthstream.models.bottlenecks.recurrent",
    "depthstream.models.bottlenecks.temporal",
    "depthstream.models.bottlenecks.nonlocal_attention",
)
_imported = False


def _register(table: dict[str, Callable[..., nn.Module]], kind: str, name: str):
    def decorator(builder: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
        if name in table and table[name] is not builder:
            raise KeyError(f"{kind} '{name}' is registered twice.")
        table[name] = builder
        return builder

    return decorator


def register_encoder(name: str):
    """Decorator: make an encoder builder available to configs as ``model.encoder: name``."""
    return _register(ENCODERS, "encoder", name)


def register_bottleneck(name: str):
    """Decorator: make a bottleneck builder available as ``model.bottleneck: name``."""
    return _register(BOTTLENECKS, "bottleneck", name)


def register_decoder(name: str):
    """Decorator: make a decoder builder available as ``model.decoder: name``."""
    return _register(DECODERS, "decoder", name)


def import_builtin_parts() -> None:
    """Import every built-in part module (those that exist) so their names are registered."""
    global _imported
    if _imported:
        return
    for module in _BUILTIN_MODULES:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as err:
            if err.name != module:  # a real missing dependency inside the module
                raise
    _imported = True


def lookup(table: dict[str, Callable[..., nn.Module]], kind: str, name: str) -> Callable[..., nn.Module]:
    """The builder registered under ``name``, or a one-sentence error listing the valid names."""
    import_builtin_parts()
    if name not in table:
        raise KeyError(f"unknown {kind} '{name}'; available: {', '.join(sorted(table))}.")
    return table[name]
