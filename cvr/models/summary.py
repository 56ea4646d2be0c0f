"""What a training summary (``model.pt``'s ``summary``, the report's training line) says of
how training stopped: whether the validation error was still falling, and, where the
wall-time net cut it short of its step budget, what that cost."""

from __future__ import annotations

import math


def still_falling(rows: list[dict], share: float = 0.25, threshold: float = 0.01) -> dict:
    """Whether the validation MSE was still falling when training stopped: its minimum over the
    last ``share`` of the evaluations below the minimum before them by more than ``threshold``."""
    mse = [r["val_mse"] for r in rows if math.isfinite(r["val_mse"])]
    if len(mse) < 4:
        return {"val_mse_still_falling": None, "val_mse_fall_last_quarter": None}
    cut = max(1, round(len(mse) * (1 - share)))
    before, recent = min(mse[:cut]), min(mse[cut:])
    fall = max(0.0, 1.0 - recent / before)
    return {"val_mse_still_falling": fall > threshold, "val_mse_fall_last_quarter": round(fall, 4)}


WALL_TIME = "wall-time budget"


def wall_time_cut(stop_reason, step: int, max_steps: int, elapsed: float, rows: list[dict],
                  max_minutes: float) -> dict:  # fmt: skip
    """Where training's wall-time net, not its step budget, stopped it: how far short it fell
    (steps run of those asked for, at what speed) and how fast the validation PSNR was still
    rising over the last quarter of the evaluations: what the cut cost."""
    cut = stop_reason == WALL_TIME
    out = {"cut_by_wall_time": cut, "max_steps": max_steps, "max_minutes": max_minutes,
           "steps_per_s": round(step / elapsed, 3) if elapsed > 0 else None}  # fmt: skip
    psnrs = [(r["step"], r["val_psnr"]) for r in rows if math.isfinite(r["val_psnr"])]
    gain = None
    if cut and len(psnrs) >= 4:
        cutoff = psnrs[max(1, round(len(psnrs) * 0.75)) - 1]
        gain = round(max(p for _, p in psnrs[len(psnrs) * 3 // 4 :]) - max(p for s, p in psnrs if s <= cutoff[0]), 3)
    out["val_psnr_gain_last_quarter_db"] = gain
    return out


def cut_sentence(summary: dict) -> str:
    """The sentence the log and the report give for a training its wall-time net cut."""
    share = 100 * summary["steps"] / max(1, summary["max_steps"])
    gain = summary.get("val_psnr_gain_last_quarter_db")
    rising = "" if gain is None else (
        f"; the validation PSNR rose {gain:.2f} dB over the last quarter of its evaluations, so the steps not run "
        "would have given a better model" if gain > 0.05 else
        f"; the validation PSNR rose {gain:.2f} dB over the last quarter of its evaluations, so little was "
        "lost")  # fmt: skip
    return (f"stopped by its wall-time net (train.max_minutes {summary['max_minutes']:g}) after {summary['steps']} of "
            f"the {summary['max_steps']} steps asked for ({share:.0f} %), at {summary['steps_per_s']} steps/s on "
            f"{summary['device']} in {summary['precision']}{rising}; the model depends on this machine's speed: "
            "raise train.max_minutes, or lower train.max_steps, for one that does not")  # fmt: skip
