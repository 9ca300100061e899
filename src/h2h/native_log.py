"""Native (C++) log lines of MediaPipe, TFLite and absl: hidden unless asked for.

MediaPipe's graphs write straight to file descriptor 2 through absl/glog ("All log messages
before absl::InitializeLog() ...", "Created TensorFlow Lite XNNPACK delegate", one "Feedback
manager requires a model with a single signature" per graph, ...), some of them from graph
threads after the call that caused them has returned. Environment variables do not silence
them: with ``GLOG_minloglevel=3 TF_CPP_MIN_LOG_LEVEL=3 ABSL_MIN_LOG_LEVEL=3`` the same 15 lines
came out for 3 frames of one pose2sim view.

So while MediaPipe models live (:func:`h2h.perception.detect_view` holds the block from model
creation to close; each backend call holds one too), fd 2 points at a temporary file. When the
outermost block ends, fd 2 is restored, the native lines are dropped (or appended to
``log_path`` / ``$H2H_NATIVE_LOG``), and every other line (Python warnings, prints) is written
to stderr then: delayed, never lost. ``H2H_VERBOSE=1`` (the CLI's ``--verbose``) leaves fd 2 alone.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
import threading
from collections.abc import Iterator

VERBOSE_ENV = "H2H_VERBOSE"
LOG_FILE_ENV = "H2H_NATIVE_LOG"

#: A line written by glog/absl (``W0000 00:00:1797527244.449984  7554 file.cc:114] ...``) or TFLite.
NATIVE_LINE = re.compile(
    r"^(?:[IWEF]\d{4} \d\d:\d\d:\d+\.\d+ +\d+ [^ \]]+:\d+\] "
    r"|INFO: Created TensorFlow Lite"
    r"|WARNING: All log messages before absl::InitializeLog\(\) is called)"
)

_lock = threading.Lock()
_depth = 0
_saved_fd: int | None = None
_capture = None
_log_path: str | None = None


def verbose() -> bool:
    """True when native log lines should be shown (``H2H_VERBOSE`` set to anything but 0/empty)."""
    return os.environ.get(VERBOSE_ENV, "") not in ("", "0")


def _flush() -> None:
    with contextlib.suppress(Exception):
        sys.stderr.flush()


def _begin(log_path: str | os.PathLike | None) -> None:
    global _saved_fd, _capture, _log_path
    _flush()
    _saved_fd = os.dup(2)
    _capture = tempfile.TemporaryFile()
    os.dup2(_capture.fileno(), 2)
    _log_path = str(log_path) if log_path else os.environ.get(LOG_FILE_ENV) or None


def _end() -> None:
    global _saved_fd, _capture
    _flush()
    os.dup2(_saved_fd, 2)
    os.close(_saved_fd)
    _saved_fd = None
    _capture.seek(0)
    data = _capture.read()
    _capture.close()
    _capture = None
    if not data:
        return
    if _log_path:
        with contextlib.suppress(OSError), open(_log_path, "ab") as fh:
            fh.write(data)
    keep = [ln for ln in data.decode("utf-8", "replace").splitlines(True) if not NATIVE_LINE.match(ln)]
    if keep:
        os.write(2, "".join(keep).encode("utf-8", "replace"))


@contextlib.contextmanager
def quiet_native_logs(log_path: str | os.PathLike | None = None) -> Iterator[None]:
    """Hide native log lines written to fd 2 for the duration (see the module docstring).

    Nested and concurrent uses share one redirection; the outermost block's ``log_path`` (else
    ``$H2H_NATIVE_LOG``) receives everything that was written, native lines included.
    """
    global _depth
    if verbose():
        yield
        return
    with _lock:
        if _depth == 0:
            _begin(log_path)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                _end()


__all__ = ["LOG_FILE_ENV", "NATIVE_LINE", "VERBOSE_ENV", "quiet_native_logs", "verbose"]
