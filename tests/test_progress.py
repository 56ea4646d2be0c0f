"""Progress in a log file: a line every 5 % of the work, never a frame per step."""

import io

from cvr.progress import STEPS_PER_LOG, progress


def test_a_log_file_gets_whole_lines_a_few_percent_apart():
    log = io.StringIO()
    for _ in progress(range(1000), desc="train", unit="step", file=log):
        pass
    text = log.getvalue()
    assert "\r" not in text
    lines = [line for line in text.splitlines() if line.strip()]
    assert 2 <= len(lines) <= STEPS_PER_LOG + 2, lines
    assert lines[-1].startswith("train: 100%") and "1000/1000" in lines[-1]


def test_a_bar_updated_by_hand_logs_alike():
    log = io.StringIO()
    bar = progress(total=200, desc="encode", unit="timestep", file=log)
    for _ in range(200):
        bar.update(1)
    bar.close()
    assert len(log.getvalue().splitlines()) <= STEPS_PER_LOG + 2



def test_a_slow_loop_keeps_its_interval_in_a_log():
    """tqdm's monitor thread sets miniters to 1 once a print is maxinterval late (10 s by
    default), after which a slow loop logs every step (a 10,000-step training did): in a log
    that interval is infinite, so the monitor never steps in."""
    import math

    bar = progress(total=400, desc="train", unit="step", file=io.StringIO())
    assert bar.maxinterval == math.inf and bar.miniters == 20
    bar.close()


def test_a_command_s_log_ends_with_its_wall_time_and_peak_memory(tmp_path, capsys):
    """What bench/scale.py --big tables per stage: the last line of every cvr command's log."""
    import re
    from pathlib import Path

    from cvr.cli import main

    golden = Path(__file__).parent / "golden" / "latent_v5.zarr"
    log = tmp_path / "logs" / "info.log"
    assert main(["--log-file", str(log), "info", str(golden)]) == 0
    last = log.read_text().splitlines()[-1]
    found = re.search(r"info finished in ([0-9.]+) s; peak memory \(RSS\) ([0-9]+) MB", last)
    assert found and 0 <= float(found.group(1)) < 600 and 20 < int(found.group(2)) < 64_000
    assert "peak memory" not in capsys.readouterr().err  # the log file's, not the terminal's


def test_a_bar_interrupted_while_tqdm_makes_it_leaves_no_traceback(monkeypatch):
    """SIGTERM (cvr raises it as an exception in the main thread) can arrive inside tqdm's
    __init__, after it set ``disable`` and before ``pos``: the half-made bar's __del__ then
    printed "Exception ignored ... AttributeError" after cvr's one-sentence error (seen in CI)."""
    import gc
    import sys

    from tqdm import std

    def interrupted(*_):
        raise KeyboardInterrupt

    monkeypatch.setattr(std.tqdm, "_get_free_pos", classmethod(interrupted))
    ignored = []
    monkeypatch.setattr(sys, "unraisablehook", ignored.append)
    for stream in (io.StringIO(), _Terminal()):
        try:
            progress(range(10), desc="decode", file=stream)
        except KeyboardInterrupt:
            pass
        else:
            raise AssertionError("the patched tqdm did not interrupt its __init__")
        gc.collect()
    assert not ignored, [str(u.exc_value) for u in ignored]


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True
