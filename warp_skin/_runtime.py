"""Warp start-up and device choice, in one place.

Warp prints a banner at ``wp.init()`` and, on a machine without an NVIDIA driver, a driver warning from
native code straight to file descriptor 2. warp_skin is a library and a command-line tool: neither should
chatter, so Warp is initialized once, lazily, with its log level at warnings and fd 2 silenced for the
duration of the driver probe. Nothing here runs at ``import warp_skin``.
"""

from __future__ import annotations

import contextlib
import os
import threading

__all__ = ["init_warp", "resolve_device"]

_init_lock = threading.Lock()
_initialized = False


@contextlib.contextmanager
def _silenced_stderr_fd():
    """Point file descriptor 2 at /dev/null while the block runs (native code writes there directly)."""
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def init_warp():
    """Import and initialize Warp once, quietly; returns the ``warp`` module."""
    global _initialized
    import warp as wp

    if _initialized:
        return wp
    with _init_lock:
        if not _initialized:
            wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)
            with _silenced_stderr_fd():
                wp.init()
            _initialized = True
    return wp


def resolve_device(device=None, *arrays):
    """The Warp device to run on: that of the first Warp array among ``arrays``, else ``device``.

    Args:
        device: a Warp device or its name (``"cpu"``, ``"cuda"``, ``"cuda:0"``), or None for Warp's
            default device.
        *arrays: inputs that may be Warp arrays; a Warp input decides the device.

    Raises:
        CaptureError: the device does not exist here (e.g. ``cuda`` on a machine without a GPU), or Warp
            inputs live on different devices.
    """
    from .capture import CaptureError

    wp = init_warp()
    warp_devices = {str(a.device): a.device for a in arrays if isinstance(a, wp.array)}
    if len(warp_devices) > 1:
        raise CaptureError(f"inputs live on different devices: {sorted(warp_devices)}")
    if warp_devices:
        found = next(iter(warp_devices.values()))
        if device is not None and str(wp.get_device(device)) != str(found):
            raise CaptureError(f"device {device!r} was asked for but the Warp inputs live on {found}")
        return found
    try:
        return wp.get_device(device)
    except (RuntimeError, ValueError) as error:
        available = ", ".join(str(d) for d in wp.get_devices())
        raise CaptureError(f"device {device!r} is not available here (available: {available}): {error}") from None
