"""Quiet command-line output: Blender's own chatter (importer INFO lines, operator reports, file
and render logs, EGL messages from the GPU context) goes to a scratch file unless --verbose,
while the command's own lines still reach the terminal. Works at the file-descriptor level,
since much of it is written by C code."""

import contextlib
import ctypes
import os
import sys
import tempfile


def _flush_all():
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        ctypes.CDLL(None).fflush(None)  # C stdio buffers (POSIX)
    except (OSError, AttributeError, TypeError):
        pass


@contextlib.contextmanager
def quiet(enabled=True):
    """Yields (say, warn): print a line to the real stdout, or a warning to the real stderr."""
    if not enabled:
        yield print, lambda text: print(f"simplex_deform: warning: {text}", file=sys.stderr)
        return
    _flush_all()
    saved_out, saved_err = os.dup(1), os.dup(2)

    def say(text):
        os.write(saved_out, f"{text}\n".encode())

    def warn(text):
        os.write(saved_err, f"simplex_deform: warning: {text}\n".encode())

    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        try:
            yield say, warn
        finally:
            _flush_all()
            os.dup2(saved_out, 1)
            os.dup2(saved_err, 2)
            os.close(saved_out)
            os.close(saved_err)
