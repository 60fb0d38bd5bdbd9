"""Progress of long work: the window manager's progress cursor in the UI, a line headless."""

import sys


class Progress:
    def __init__(self, context, title):
        self.title = title
        self.wm = context.window_manager if getattr(context, "window", None) else None
        self._last = -1

    def __enter__(self):
        if self.wm is not None:
            self.wm.progress_begin(0, 100)
        return self

    def __call__(self, fraction, text):
        percent = int(round(100 * max(0.0, min(1.0, fraction))))
        if self.wm is not None:
            self.wm.progress_update(percent)
        elif percent // 10 != self._last // 10 or percent == 100:
            print(f"{self.title}: {percent:3d}% {text}", file=sys.stderr, flush=True)
        self._last = percent

    def __exit__(self, *exc):
        if self.wm is not None:
            self.wm.progress_end()
        return False
