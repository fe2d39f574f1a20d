"""Warp start-up and device choice, in one place.

A library must not change its host's state: warp_skin initializes Warp lazily (on the first call that
needs it, never at ``import warp_skin``) and leaves ``wp.config`` and the process's file descriptors as
the host set them. Quieting Warp's banner and the CUDA-driver warning (:func:`quiet_warp`,
:func:`silenced_stderr_fd`) is for processes warp_skin owns: the command line and its Dask workers.
"""

from __future__ import annotations

import contextlib
import os
import threading

from .errors import DeviceError

__all__ = ["init_warp", "is_warp_array", "quiet_warp", "resolve_device", "silenced_stderr_fd"]

_init_lock = threading.Lock()
_initialized = False


def init_warp():
    """Import and initialize Warp once (thread-safe); returns the ``warp`` module."""
    global _initialized
    import warp as wp

    if not _initialized:
        with _init_lock:
            if not _initialized:
                wp.init()
                _initialized = True
    return wp


def is_warp_array(value) -> bool:
    """Whether ``value`` is a Warp array, without importing Warp when nothing has yet."""
    import sys

    warp = sys.modules.get("warp")
    return warp is not None and isinstance(value, warp.array)


def resolve_device(device=None, *arrays):
    """The Warp device to run on: that of the Warp arrays among ``arrays``, else ``device``.

    Args:
        device: a Warp device or its name (``"cpu"``, ``"cuda"``, ``"cuda:0"``), or None for Warp's
            default device.
        *arrays: inputs that may be Warp arrays; a Warp input decides the device.

    Raises:
        DeviceError: the device does not exist here (e.g. ``cuda`` on a machine without a GPU), or Warp
            inputs live on different devices, or on another device than ``device``.
    """
    wp = init_warp()
    warp_devices = {str(a.device): a.device for a in arrays if isinstance(a, wp.array)}
    if len(warp_devices) > 1:
        raise DeviceError(f"inputs live on different devices: {sorted(warp_devices)}")
    try:
        wanted = None if device is None else wp.get_device(device)
    except (RuntimeError, ValueError) as error:
        available = ", ".join(str(d) for d in wp.get_devices())
        raise DeviceError(f"device {device!r} is not available here (available: {available}): {error}") from None
    if warp_devices:
        found = next(iter(warp_devices.values()))
        if wanted is not None and str(wanted) != str(found):
            raise DeviceError(f"device {device!r} was asked for but the Warp inputs live on {found}")
        return found
    return wanted if wanted is not None else wp.get_device()


@contextlib.contextmanager
def silenced_stderr_fd():
    """Point file descriptor 2 at /dev/null while the block runs: Warp's CUDA driver probe writes its
    warning there from native code, past Python's sys.stderr."""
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


def quiet_warp():
    """Initialize Warp for a process warp_skin owns (the command line, its own Dask workers): no banner, no
    per-module load lines, no driver warning. Only such a process may set ``wp.config``; the library never
    does it for its host.
    """
    import warp as wp

    wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)  # no banner, no module-load lines
    with silenced_stderr_fd():
        return init_warp()
