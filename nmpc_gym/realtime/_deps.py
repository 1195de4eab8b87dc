"""Optional dependencies of the real-time runner, imported where they are used."""

from __future__ import annotations

from types import ModuleType

__all__ = ["require_zmq"]


def require_zmq() -> ModuleType:
    """The ``zmq`` module (pyzmq), or an ``ImportError`` naming the extra to install."""
    try:
        import zmq
    except ImportError:
        raise ImportError(
            "the real-time runner needs pyzmq: pip install 'nmpc_gym[realtime]'"
        ) from None
    return zmq
