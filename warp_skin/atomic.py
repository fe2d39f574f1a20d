"""The file primitives every layer uses. Atomic writes: every file warp_skin writes is written in a new
folder beside it and renamed into place only when complete, so that a failed or interrupted write leaves
neither a partial file nor a clobbered one. And the one checked read of a JSON document."""

import contextlib
import json
import os
import re
import shutil
import tempfile
from pathlib import Path

from .errors import FileFormatError

__all__ = ["atomic_path", "atomic_write", "input_file", "make_folders", "read_json_document"]


def _umask() -> int:
    """The process's umask, read without changing it (``os.umask`` sets it, racing other threads)."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    return 0o022


@contextlib.contextmanager
def atomic_path(path):
    """A path to write ``path`` through, renamed over ``path`` only when the block succeeds.

    A failed or interrupted write leaves neither a partial file nor a clobbered old one. The path is
    ``path``'s own name in a new private folder beside ``path`` (removed at the end), so it keeps the
    suffix (USD picks its format by it) and no file is there until the block writes one: the writer
    creates the file rather than truncating one (ext4 and XFS write a truncated file's data out when it
    is closed, and the close waits for that; a new file's data is written out later). The file ends with
    the permissions a plain ``open(path, "w")`` would give.

    Raises:
        FileFormatError: the folder does not exist, or nothing can be written there.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise FileFormatError(f"{path}: folder {folder} does not exist")
    if path.is_dir():
        raise FileFormatError(f"{path}: is a folder, not a file")
    try:
        scratch = tempfile.mkdtemp(prefix=".ws", dir=folder)
    except OSError as error:  # named by the path asked for, not by the temporary folder beside it
        raise FileFormatError(f"{path}: cannot write here ({error.strerror or error})") from None
    temporary = Path(scratch) / path.name
    try:
        yield temporary
        os.chmod(temporary, 0o666 & ~_umask())
        os.replace(temporary, path)
    except OSError as error:
        if error.filename is not None and Path(error.filename) != temporary:
            raise  # another file's fault: its own name says which
        raise FileFormatError(f"{path}: cannot write ({error.strerror or error}); nothing was written") from None
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def make_folders(path) -> None:
    """Create the missing folders above an output file (as Houdini's ROPs do), or say which part of the path
    is in the way."""
    folder = Path(path).parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        blocker = next((p for p in [folder, *folder.parents] if p.exists() and not p.is_dir()), folder)
        raise FileFormatError(f"{path}: cannot make its folder: {blocker} is a file, not a folder") from None
    except OSError as error:
        raise FileFormatError(f"{path}: cannot make its folder {folder} ({error.strerror or error})") from None


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb"):
    """Write through a stream on a temporary file, renamed over ``path`` on success (see :func:`atomic_path`)."""
    with atomic_path(path) as temporary, open(temporary, mode) as stream:
        yield stream


def input_file(path, what: str) -> Path:
    """``path`` as a Path if it is a file to read; else a FileFormatError saying it is a folder or missing
    (``what``: ``"mesh file"``)."""
    path = Path(path)
    if path.is_dir():
        raise FileFormatError(f"{path}: is a folder, not a {what}")
    if not path.is_file():
        raise FileFormatError(f"{path}: no such {what}")
    return path


_JSON_LITERAL = re.compile(rb"\b(?:true|false|null)\b")


def read_json_document(path, *, literals: list | None = None) -> object:
    """A JSON file's document; a FileFormatError names the file when it is missing, not JSON or nested
    too deeply. ``literals``: a list that gets True appended when the text holds a ``true``, ``false``
    or ``null`` token (numpy would read a boolean among numbers as 0 or 1 without a word)."""
    try:
        with open(path, "rb") as stream:
            data = stream.read()
        if literals is not None:
            literals.append(_JSON_LITERAL.search(data) is not None)  # one pass over the bytes
        return json.loads(data.decode("utf-8"))
    except FileNotFoundError:
        raise FileFormatError(f"{path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise FileFormatError(f"{path}: not valid JSON (truncated or foreign file?): {error}") from None
    except ValueError as error:  # a number of thousands of digits (Python's int conversion limit)
        raise FileFormatError(f"{path}: a number too long to read ({str(error).split(':')[0]})") from None
    except RecursionError:
        raise FileFormatError(f"{path}: JSON nested too deeply") from None
