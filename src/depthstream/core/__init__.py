"""depthstream.core: the small I/O helpers every layer may use (checkpoint files, device choice).

It imports nothing else of depthstream, so ``geometry`` up to ``cli`` can all depend on it.
"""
