"""Progress bars that suit a terminal and a log file alike.

On a terminal: tqdm's bar, redrawn in place. Without one (a SLURM log, ``make run > log``):
the same status as a line of its own every 5 % of the work (every minute where the total is
unknown), so a log stays short and reads from top to bottom.
"""

from __future__ import annotations

import math
import re
import sys

from tqdm.auto import tqdm

STEPS_PER_LOG = 20  # lines a finished bar leaves in a log


class _Bar(tqdm):
    """tqdm with a space between a rate and its unit: "4.20 timestep/s", "1.48 s/timestep"."""

    @staticmethod
    def format_meter(*args, **kwargs):
        text = tqdm.format_meter(*args, **kwargs)
        unit = kwargs.get("unit", "it")
        return re.sub(rf"([\d?]){re.escape(unit)}/s\b", rf"\1 {unit}/s", text).replace(f"s/{unit}", f" s/{unit}")

    def close(self) -> None:
        # A bar whose __init__ was cut short (SIGTERM or Ctrl-C arrives while tqdm makes it)
        # has no position yet; tqdm's close, which __del__ calls, would print a traceback for it
        # as "Exception ignored" after cvr's one-sentence error.
        if "pos" not in self.__dict__:
            self.disable = True
            with self.get_lock():
                self._instances.discard(self)
            return
        super().close()


class _Lines:
    """A stream for tqdm that turns its in-place redraws into whole lines."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, text: str) -> None:
        text = text.replace("\r", "").replace("\x1b[A", "")
        if text.strip():
            self.stream.write(text.rstrip("\n") + "\n")

    def flush(self) -> None:
        self.stream.flush()


def _is_terminal(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


def progress(iterable=None, *, total: int | None = None, file=None, **kwargs) -> tqdm:
    """``tqdm(iterable, ...)``, shaped for the stream it writes to (stderr by default)."""
    stream = file if file is not None else sys.stderr
    if total is None and iterable is not None and hasattr(iterable, "__len__"):
        total = len(iterable)
    if _is_terminal(stream):
        return _Bar(iterable, total=total, file=stream, **kwargs)
    # maxinterval: tqdm's monitor thread would otherwise drop miniters to 1 once a print is
    # 10 s late, and a slow loop would log every step from then on
    if total:
        kwargs.update(mininterval=0, miniters=max(1, math.ceil(total / STEPS_PER_LOG)), maxinterval=math.inf)
    else:
        kwargs.update(mininterval=60, maxinterval=math.inf)
    return _Bar(iterable, total=total, file=_Lines(stream), ascii=True, dynamic_ncols=False, ncols=100, **kwargs)
