"""Quiet command-line output: Blender's own chatter (importer INFO lines, operator reports, file
and render logs, EGL messages from the GPU context) goes to a scratch file unless --verbose,
while the command's own lines still reach the terminal. Works at the file-descriptor level,
since much of it is written by C code."""

import contextlib
import ctypes
import io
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


def _writer(stream, fd, saved_fd, prefix):
    """Print to `stream` as it was: through the saved copy of `fd` when the stream writes to
    `fd` (the terminal, a pipe), else to the stream itself (pytest's capture, a StringIO)."""
    try:
        backed = stream.fileno() == fd
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
        backed = False
    if backed:
        def write(text):
            try:
                os.write(saved_fd, f"{prefix}{text}\n".encode())
            except BrokenPipeError:
                pass  # the reader is gone (`| head`): the command still finishes its work
        return write
    return lambda text: print(f"{prefix}{text}", file=stream, flush=True)


@contextlib.contextmanager
def quiet(enabled=True):
    """Yields (say, warn): print a line to the real stdout, or a warning to the real stderr."""
    if not enabled:
        yield print, lambda text: print(f"simplex_deform: warning: {text}", file=sys.stderr)
        return
    _flush_all()
    saved_out, saved_err = os.dup(1), os.dup(2)
    say = _writer(sys.stdout, 1, saved_out, "")
    warn = _writer(sys.stderr, 2, saved_err, "simplex_deform: warning: ")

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
