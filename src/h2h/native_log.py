"""Native (C++) log lines of MediaPipe, TFLite and absl: hidden unless asked for.

MediaPipe's graphs write straight to file descriptor 2 through absl/glog ("All log messages
before absl::InitializeLog() ...", "Created TensorFlow Lite XNNPACK delegate", one "Feedback
manager requires a model with a single signature" per graph, ...). Environment variables do not
silence them: with ``GLOG_minloglevel=3 TF_CPP_MIN_LOG_LEVEL=3 ABSL_MIN_LOG_LEVEL=3`` the same 15
lines came out for 3 frames of one pose2sim view. So the calls that make them (model creation,
inference, reset, close) run with fd 2 pointed at ``os.devnull``, or at ``H2H_NATIVE_LOG`` when
that names a file. ``H2H_VERBOSE=1`` (the CLI's ``--verbose``) leaves fd 2 alone.

Python's own ``sys.stderr`` writes inside such a block go to the same place, so keep the blocks
around the native calls only: an exception leaves the block before it is printed.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Iterator

VERBOSE_ENV = "H2H_VERBOSE"
LOG_FILE_ENV = "H2H_NATIVE_LOG"

_lock = threading.Lock()
_depth = 0
_saved_fd: int | None = None


def verbose() -> bool:
    """True when native log lines should be shown (``H2H_VERBOSE`` set to anything but 0/empty)."""
    return os.environ.get(VERBOSE_ENV, "") not in ("", "0")


@contextlib.contextmanager
def quiet_native_logs(log_path: str | os.PathLike | None = None) -> Iterator[None]:
    """Send file descriptor 2 to ``log_path`` (default ``$H2H_NATIVE_LOG``, else the null
    device) for the duration; nested and concurrent uses share one redirection."""
    global _depth, _saved_fd
    if verbose():
        yield
        return
    target = log_path or os.environ.get(LOG_FILE_ENV) or os.devnull
    with _lock:
        if _depth == 0:
            with contextlib.suppress(Exception):
                sys.stderr.flush()
            _saved_fd = os.dup(2)
            fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
            os.dup2(fd, 2)
            os.close(fd)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0 and _saved_fd is not None:
                with contextlib.suppress(Exception):
                    sys.stderr.flush()
                os.dup2(_saved_fd, 2)
                os.close(_saved_fd)
                _saved_fd = None


__all__ = ["LOG_FILE_ENV", "VERBOSE_ENV", "quiet_native_logs", "verbose"]
