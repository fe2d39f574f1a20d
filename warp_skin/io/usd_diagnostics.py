"""usd-core's own diagnostics, kept inside warp_skin's messages instead of printed on stderr.

While a :class:`UsdDiagnostics` is alive, usd-core's warnings and status messages go to it (its
``UsdUtils.CoalescingDiagnosticDelegate``; with a delegate registered, usd-core prints none of them), and
:func:`usd_message` turns a ``Tf.ErrorException``'s text into one line: each error's own message, in order,
without the C++ function, file, line and namespace usd-core puts around it.
"""

from __future__ import annotations

import re

__all__ = ["UsdDiagnostics", "missing_assets", "usd_message"]

_NAMESPACE = re.compile(r"\bpxrInternal_v[0-9_]+?__pxrReserved__::")
_TF_ERROR = re.compile(r"Error in '.*?' at line \d+ in file .*? : '(.*?)'\s*(?=\n\s*Error in '|$)", re.S)
_RECOMPOSING = re.compile(r"\s*\((?:Recomposing|instantiating) stage on stage @[^@]*@ <0x[0-9a-f]+>\)\s*$")
_MISSING = re.compile(r"Could not (?:load sublayer|open asset) @([^@]*)@")


def usd_message(text) -> str:
    """One line from usd-core's text: its messages joined with ``; ``, namespaces and call sites left out."""
    text = _NAMESPACE.sub("", str(text))
    messages = _TF_ERROR.findall(text) or [text]
    lines = [" ".join(_RECOMPOSING.sub("", message).split()) for message in messages]
    return "; ".join(dict.fromkeys(line for line in lines if line))


def missing_assets(messages: list[str]) -> list[str]:
    """The files usd-core could not open for a sublayer, reference or payload, in order, once each."""
    return list(dict.fromkeys(match for message in messages for match in _MISSING.findall(message)))


class UsdDiagnostics:
    """Collects usd-core's warnings and status messages while alive (none reach stderr)."""

    def __init__(self):
        from pxr import UsdUtils

        self._delegate = UsdUtils.CoalescingDiagnosticDelegate()
        self._messages: list[str] = []

    def messages(self) -> list[str]:
        """Every message so far, each as one line (see :func:`usd_message`), in order, once each."""
        for diagnostic in self._delegate.TakeUncoalescedDiagnostics():
            line = usd_message(diagnostic.commentary)
            if line and line not in self._messages:
                self._messages.append(line)
        return list(self._messages)

    def since(self, count: int) -> list[str]:
        """The messages after the first ``count``."""
        return self.messages()[count:]
