"""Metrics: the autoencoder against SZ3, ZFP and the paper's wavelets at the same bytes (``cvr metrics``).

Per timestep and variable, on data normalised to [0, 1] with the min and max of
``stats.json``:

* MSE and PSNR = 10 log10(1 / MSE), MAX = 1 as the paper;
* ``psnr_range`` = 20 log10(range) - 10 log10(MSE) with the volume's own value range, SZ's
  definition (the same in original units, since the variable's span cancels);
* NRMSE = sqrt(MSE) / range; the largest absolute error, normalised and in original units;
* SSIM per z-slice (square window, data range 1), averaged over the slices;
* bits per value, and compress and decompress throughput in Mvoxels/s.

Every baseline gets, per (t, k) volume, the autoencoder's bytes per volume (its latents
plus an equal share of the decoder's weights), matched by bisection on its own knob.
Writes ``metrics.csv``, ``summary.json`` and ``psnr.png``.

``cvr metrics --curve`` scores every baseline at a series of ratios on a few timesteps and
writes ``rate_distortion.csv``, ``rate_distortion.json`` and ``rate_distortion.png``.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np

from cvr.codecs import build_baselines
from cvr.codecs.abc import Plan, get_codec, target_of, with_default_target, write_store
from cvr.codecs.base import timed
from cvr.config import for_stage
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore
from cvr.formats.raw import known_at, open_raw
from cvr.formats.stats import load_stats, ranges, to_unit
from cvr.outputs import atomic_path, claim, claim_folder, read_json, write_csv, write_json
from cvr.parallel import block_timesteps, dask_workers, map_timesteps, use_all_cores
from cvr.plots import label_of, plot_curve, plot_psnr
from cvr.progress import progress
from cvr.quality import error_metrics, mean_psnr, psnr

log = logging.getLogger("cvr")

#: what the metrics stage writes into its folder (a folder of these alone is its own)
METRICS_FILES = ("metrics.csv", "summary.json", "psnr.png", "rate_distortion.csv", "rate_distortion.json",
                 "rate_distortion.png", "blocks", "candidates")  # fmt: skip

#: method names of the candidates encode tried and did not keep (``candidate-<codec>``)
CANDIDATE = "candidate-"

FIELDS = ["timestep", "variable", "method", "bytes", "ratio", "bits_per_value", "mse", "psnr", "psnr_range",
          "nrmse", "max_abs_error", "max_abs_error_original", "ssim", "compress_mvox_s",
          "decompress_mvox_s"]  # fmt: skip


def score_codec(codec, ref: np.ndarray, budget: int, span: float, ssim_window: int | None,
                known: np.ndarray | None = None) -> dict:  # fmt: skip
    """Compress ``ref`` to ``budget`` bytes, decompress, and measure everything (the errors at the
    ``known`` voxels alone where given: :func:`cvr.quality.error_metrics`).

    Compress throughput is of one encode at the knob that matched the bytes (what a user
    who knows the knob pays); ``match_seconds`` is the whole search.
    """
    blob, t_match = timed(codec.compress, ref, budget)
    t_compress = codec.encode_seconds or t_match
    rec, t_decompress = timed(codec.decompress, blob)
    nbytes = codec.counted_bytes(blob)
    vox = ref.size
    return {
        "method": codec.name,
        "bytes": nbytes,
        "stored_bytes": len(blob),
        "bits_per_value": 8 * nbytes / vox,
        "compress_mvox_s": vox / t_compress / 1e6,
        "decompress_mvox_s": vox / t_decompress / 1e6,
        "match_seconds": t_match,
        **error_metrics(ref, rec, span, ssim_window, known),
    }


def _mean(values) -> float | None:
    v = np.array([x for x in values if x is not None], dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else None


def _summarise(rows: list[dict], method: str, raw_bytes: int, labels: dict, voxels: int) -> dict:
    mine = [r for r in rows if r["method"] == method]
    mse = np.array([r["mse"] for r in mine])
    total = round(sum(r["bytes"] for r in mine))
    finite = [r["psnr"] for r in mine if math.isfinite(r["psnr"])]
    mean_mse = float(mse.mean())
    seconds_c = [voxels / (r["compress_mvox_s"] * 1e6) for r in mine if r.get("compress_mvox_s")]
    seconds_d = [voxels / (r["decompress_mvox_s"] * 1e6) for r in mine if r.get("decompress_mvox_s")]
    return {
        "method": method,
        "label": label_of(method, labels),
        "bytes": total,
        "ratio": raw_bytes / total,
        "bits_per_value": 8 * total / (raw_bytes / 4),
        "mean_mse": mean_mse,
        "mean_psnr": mean_psnr(r["psnr"] for r in mine),
        "min_psnr": float(np.min(finite)) if finite else None,
        "psnr_of_mean_mse": None if mean_mse == 0 else psnr(mean_mse),
        "mean_psnr_range": _mean(r["psnr_range"] for r in mine),
        "mean_nrmse": _mean(r["nrmse"] for r in mine),
        "max_abs_error": float(max(r["max_abs_error"] for r in mine)),
        "max_abs_error_original": float(max(r["max_abs_error_original"] for r in mine)),
        "mean_ssim": _mean(r.get("ssim") for r in mine),
        "compress_mvox_s": voxels * len(seconds_c) / sum(seconds_c) / 1e6 if seconds_c else None,
        "decompress_mvox_s": voxels * len(seconds_d) / sum(seconds_d) / 1e6 if seconds_d else None,
        "mean_psnr_per_variable": {
            var: mean_psnr(r["psnr"] for r in mine if r["variable"] == var)
            for var in dict.fromkeys(r["variable"] for r in mine)
        },
    }


class _Inputs:
    """What both the table and the curve read: the raw store, normalisation, latent store."""

    def __init__(self, config: dict, raw_path, stats_path, latent_path):
        self.raw = open_raw(raw_path)
        self.data = self.raw["data"]
        self.t, self.k, z, y, x = self.data.shape
        self.voxels = z * y * x
        self.vmin, self.span = ranges(load_stats(stats_path, self.raw))
        self.store = LatentStore(latent_path, device=config["train"]["device"], nonfinite="fill")
        self.names = list(self.raw.attrs["variables"])
        self.mask = self.raw.get("mask", None)
        use_all_cores()  # map_timesteps shares them out among its workers

    def unit(self, volume: np.ndarray, v: int) -> np.ndarray:
        return to_unit(volume, self.vmin[v], self.span[v])

    def known(self, i: int, v: int) -> np.ndarray | None:
        return known_at(self.mask, i, v)

    @property
    def budget(self) -> int:
        """The bytes each baseline is first given a volume: the store's total over the volumes."""
        return int(self.store.bytes["total_bytes"] // (self.t * self.k))


def compute_metrics(config: dict, raw_path, stats_path, latent_path, out_dir, candidates=()) -> dict:
    """Every timestep's metrics, then the table, the summary and the plot in ``out_dir``; with
    ``candidates`` (stores of the codecs encode did not keep, :func:`unkept_candidates`), their
    rows too (:func:`candidate_rows`)."""
    claim_folder(out_dir, "metrics", [raw_path, stats_path, latent_path], METRICS_FILES)
    inp = _Inputs(config, raw_path, stats_path, latent_path)
    rows = _rebalanced(config, inp, _metric_rows(config, inp, range(inp.t)))
    more, labels = candidate_rows(config, inp, candidates)
    return _write_metrics(config, inp, rows + more, out_dir, labels)


def unkept_candidates(latent_path) -> list[dict]:
    """The candidates ``encode.codec: auto`` tried and did not keep, from the store's attrs
    (``codec``, ``label`` and their sample figures); none where there was no choice."""
    choice = (LatentStore(latent_path, device="cpu").attrs.get("codec") or {}).get("choice") or {}
    return [c for c in choice.get("candidates", []) if c["codec"] != choice.get("chosen")]


def candidate_stores(cfg: dict, raw: Path, stats: Path, latent: Path, model: Path, out: Path) -> list[Path]:
    """Each candidate ``encode.codec: auto`` tried and did not keep, encoded over the whole
    dataset through the codec registry, at the target the choice was made at (the same config,
    that codec), into the metrics folder, for the table to score beside the kept store
    (``metrics.candidates``)."""
    if not cfg["metrics"]["candidates"]:
        return []
    load_stats(stats, open_raw(raw))  # the stage's inputs refused in the stage's own order, the store's last
    others = unkept_candidates(latent)
    if not others:
        return []
    if not Path(model).exists():
        log.warning("metrics: %s is missing, so the candidates encode did not keep (%s) are not scored",
                    model, ", ".join(c["label"] for c in others))  # fmt: skip
        return []
    claim_folder(out, "metrics", [raw, stats, latent], METRICS_FILES)  # before anything is written in it
    aimed = with_default_target(cfg)  # the candidate at the ratio the choice was made at
    stores = []
    for c in others:
        where = candidate_path(out, c["codec"])
        where.parent.mkdir(exist_ok=True)
        log.info("metrics: encoding the candidate encode did not keep, %s, to %s", c["label"], where)
        config = for_stage({**aimed, "encode": {**aimed["encode"], "codec": c["codec"]}}, "encode")
        codec = get_codec(c["codec"], f"{latent}: candidate")(config, raw, stats, model)
        plan = Plan(codec.name, codec.plan(target_of(config["encode"])), {"mode": "candidate of auto, not kept",
                                                                          "chosen": codec.name})  # fmt: skip
        write_store(codec, plan, claim(where, "latent", [raw, stats, model]), [raw, stats, model])
        stores.append(where)
    return stores


def candidate_path(out_dir, codec: str) -> Path:
    """Where the metrics stage keeps the store of a candidate encode did not keep."""
    return Path(out_dir) / "candidates" / f"{codec}.zarr"


def candidate_rows(config: dict, inp: _Inputs, stores) -> tuple[list, dict]:
    """The rows of each candidate's store (``candidate-<codec>``): every (timestep, variable)
    scored at the candidate's own bytes, as the kept store's rows are; and their labels."""
    rows, labels, window = [], {}, config["metrics"]["ssim_window"]
    for path in stores:
        store = LatentStore(path, device=config["train"]["device"], nonfinite="fill")
        if store.shape != (inp.t, inp.k, *inp.data.shape[2:]):
            raise CvrError(f"{path}: its shape {store.shape} is not the dataset's {inp.data.shape}.")
        method = CANDIDATE + store.method
        labels[method] = f"{store.label} (candidate, not kept)"
        per_volume = store.bytes["total_bytes"] / (inp.t * inp.k)

        def one_timestep(i: int, store=store, method=method, per_volume=per_volume) -> list[dict]:
            volume = inp.data[i]
            decoded, seconds = timed(store.decode_timestep, i, "original")
            return [{"timestep": i, "variable": inp.names[v], "ratio": inp.voxels * 4 / per_volume,
                     **_store_row(store, method, per_volume, inp.voxels, seconds / inp.k, inp.unit(volume[v], v),
                                  inp.unit(decoded[v], v), inp.span[v], window, inp.known(i, v))}
                    for v in range(inp.k)]  # fmt: skip

        rows += [r for part in map_timesteps(one_timestep, list(range(inp.t)), config, desc="candidate")
                 for r in part]  # fmt: skip
    return rows, labels


def metrics_block(config: dict, raw_path, stats_path, latent_path, block: int, out) -> Path:
    """The rows of one block of timesteps (of ``config['blocks']``), to a JSON file."""
    inp = _Inputs(config, raw_path, stats_path, latent_path)
    steps = block_timesteps(inp.t, config["blocks"], block)
    rows = _metric_rows(config, inp, steps)
    with atomic_path(out, "metrics-block", [raw_path, stats_path, latent_path]) as tmp:
        Path(tmp).write_text(json.dumps({"cvr_output": "metrics-block", "block": block, "timesteps": list(steps),
                                         "rows": rows}, default=float))  # fmt: skip
    log.info("wrote %s: metrics of timesteps %s", out, list(steps))
    return Path(out)


def metrics_gather(config: dict, raw_path, stats_path, latent_path, block_paths, out_dir, candidates=()) -> dict:
    """The table, summary and plot from every block's rows, as one job would have written them
    (and the rows of ``candidates``, the stores of the codecs encode did not keep, scored here)."""
    claim_folder(out_dir, "metrics", [raw_path, stats_path, latent_path], METRICS_FILES)
    inp = _Inputs(config, raw_path, stats_path, latent_path)
    parts = sorted((read_json(p, "metrics block") for p in block_paths), key=lambda b: b["block"])
    covered = [t for part in parts for t in part["timesteps"]]
    if covered != list(range(inp.t)):
        raise CvrError(f"{out_dir}: the metrics blocks cover timesteps {covered}, not 0..{inp.t - 1} once each.")
    rows = _rebalanced(config, inp, [r for part in parts for r in part["rows"]])
    more, labels = candidate_rows(config, inp, candidates)
    return _write_metrics(config, inp, rows + more, out_dir, labels)


def _store_row(store: LatentStore, method: str, nbytes: float, voxels: int, seconds: float, ref: np.ndarray,
               rec: np.ndarray, span: float, window: int | None, known: np.ndarray | None = None) -> dict:  # fmt: skip
    """A store's row for one volume: its bytes a volume, the encode stage's throughput, the
    decode's (``seconds`` for this volume) and the errors of ``rec`` against ``ref``."""
    return {"method": method, "bytes": nbytes, "stored_bytes": nbytes, "bits_per_value": 8 * nbytes / voxels,
            "compress_mvox_s": store.attrs.get("timing", {}).get("encode_mvox_s"),
            "decompress_mvox_s": voxels / seconds / 1e6, **error_metrics(ref, rec, span, window, known)}  # fmt: skip


def _decode_seconds(store: LatentStore, timesteps, device: str) -> dict[int, float]:
    """Seconds to decode each of ``timesteps`` (every variable) of ``store``, in order, nothing
    else running: as ``cvr decode`` reads a store. Timed inside the metrics' tasks, the store's
    decode had shared the cores with the baselines' encodes in the other tasks (pysz holding
    Python's lock for a volume at a time), and a store coded from the timesteps before read 1.8
    Mvox/s there where it decodes at 11 in a pass (150 timesteps of 2 x 32^3). One timestep is
    decoded first, untimed, by another reader: the process's first decode loads the base codecs'
    libraries and starts the decoding threads: a store of 3 timesteps of 1 x 256 x 256 read 2.3
    Mvox/s in a fresh process, 19.9 in a second pass (the baselines are timed after their first
    calls too)."""
    timesteps = list(timesteps)
    if timesteps:  # what a process sets up once (libraries loaded, threads started) is not a timestep's
        LatentStore(store.path, device=device, nonfinite="fill").decode_timestep(timesteps[0], "original")
    store = LatentStore(store.path, device=device, nonfinite="fill")  # a fresh reader: nothing decoded yet
    out = {}
    for i in progress(timesteps, desc="metrics: the store's decode", unit="timestep"):
        _, out[i] = timed(store.decode_timestep, i, "original")
    return out


def _metric_rows(config: dict, inp: _Inputs, timesteps) -> list[dict]:
    mcfg = config["metrics"]
    t, k, voxels = inp.t, inp.k, inp.voxels
    accounting = inp.store.bytes
    ae_bytes = accounting["total_bytes"] / (t * k)
    budget = inp.budget
    window = mcfg["ssim_window"]
    timesteps = list(timesteps)
    decode_seconds = _decode_seconds(inp.store, timesteps, config["train"]["device"])
    n_codecs = len(build_baselines(mcfg))
    # fewer timesteps than twice the workers: a task a baseline (and one for the store's rows), so
    # that one timestep does not keep one core busy alone (16 x 1024 x 1024: 14 baselines in turn);
    # else a task a timestep, its volume read once
    split = len(timesteps) < 2 * dask_workers(config, len(timesteps) * (n_codecs + 1))
    every = tuple(range(n_codecs))
    parts = [(i, *p) for i in timesteps for p in ([(True, ()), *((False, (j,)) for j in every)] if split
                                                  else [(True, every)])]  # fmt: skip

    def one_part(part: tuple) -> dict:
        """Timestep i's rows of the store (where ``store``) and of the baselines ``mine``, by
        (baseline or None, variable)."""
        i, store, mine = part
        codecs = build_baselines(mcfg)  # per task: codecs keep no state, but do not share them
        volume = inp.data[i]
        out = {}
        if store:
            decoded_all = inp.store.decode_timestep(i, "original")  # its time: decode_seconds, a variable's share
        for v in range(k):
            ref, known = inp.unit(volume[v], v), inp.known(i, v)
            if store:
                decoded, seconds = decoded_all[v], decode_seconds[i] / k
                out[None, v] = _store_row(inp.store, inp.store.method, ae_bytes, voxels, seconds, ref,
                                          inp.unit(decoded, v), inp.span[v], window, known)  # fmt: skip
            for c in mine:
                out[c, v] = score_codec(codecs[c], ref, budget, inp.span[v], window, known)
        for (_, v), r in out.items():
            r.update(timestep=i, variable=inp.names[v], ratio=voxels * 4 / r["bytes"])
        return out

    done: dict = {}
    for (i, *_), got in zip(parts, map_timesteps(one_part, parts, config, desc="metrics",
                                                unit="part" if split else "timestep"), strict=True):  # fmt: skip
        done.update({(i, *key): row for key, row in got.items()})
    # in the order of the table: a timestep, a variable, the store's row then each baseline's
    return [done[i, j, v] for i in timesteps for v in range(k) for j in [None, *range(n_codecs)]]


#: a baseline that left more than this share of the store's bytes unspent (volumes it codes in
#: fewer: constant, or mostly empty) has them given to its volumes that filled their budget
REBALANCE_UNSPENT = 0.05
#: a volume within this share of its budget filled it (a stream's size steps: SZ3's bisection)
REBALANCE_FILLED = 0.95


def _rebalanced(config: dict, inp: _Inputs, rows: list[dict]) -> list[dict]:
    """``rows`` with each baseline's unspent bytes given to its other volumes, so that it is
    scored at the store's total bytes, as the store spends its bytes where the data needs them.

    Every baseline is first given the same bytes a volume, the store's total over the volumes;
    on a volume it codes in fewer (a constant or mostly empty one) the rest went unspent, and it
    was scored at fewer bytes than the store. Here the bytes unspent over all volumes are shared
    equally among the volumes that filled their budget, and those are coded again at the larger
    budget (one round: a volume that now fills less leaves its rest unspent)."""
    budget = inp.budget  # as _metric_rows gave each volume
    again: dict[int, list[tuple[str, int, int]]] = {}  # timestep: (method, variable, budget)
    for method in [c.name for c in build_baselines(config["metrics"])]:
        mine = [r for r in rows if r["method"] == method]
        unspent = sum(max(0.0, budget - r["bytes"]) for r in mine)
        filled = [r for r in mine if r["bytes"] >= REBALANCE_FILLED * budget]
        if not mine or not filled or unspent <= REBALANCE_UNSPENT * budget * len(mine):
            continue
        more = int(budget + unspent / len(filled))
        for r in filled:
            again.setdefault(int(r["timestep"]), []).append((method, inp.names.index(r["variable"]), more))
    if not again:
        return rows
    window = config["metrics"]["ssim_window"]

    def one_timestep(i: int) -> dict:
        by_name = {c.name: c for c in build_baselines(config["metrics"])}
        volume, out = inp.data[i], {}
        for method, v, more in again[i]:
            row = score_codec(by_name[method], inp.unit(volume[v], v), more, inp.span[v], window, inp.known(i, v))
            row.update(timestep=i, variable=inp.names[v], ratio=inp.voxels * 4 / row["bytes"], budget=more)
            out[method, inp.names[v]] = row
        return out

    steps = sorted(again)
    done = {}
    for i, part in zip(steps, map_timesteps(one_timestep, steps, config, desc="metrics, unspent bytes"), strict=True):
        done.update({(i, *key): row for key, row in part.items()})
    log.info("metrics: %s left bytes unspent on some volumes; coded again on %d volumes with them",
             ", ".join(sorted({m for ms in again.values() for m, _, _ in ms})), len(done))  # fmt: skip
    return [done.get((int(r["timestep"]), r["method"], r["variable"]), r) for r in rows]


def _write_metrics(config: dict, inp: _Inputs, rows: list[dict], out_dir, candidates: dict | None = None) -> dict:
    out_dir = Path(out_dir)
    mcfg = config["metrics"]
    voxels = inp.voxels
    accounting = inp.store.bytes
    budget = inp.budget
    labels = {inp.store.method: inp.store.label, **{c.name: c.label for c in build_baselines(mcfg)},
              **(candidates or {})}  # fmt: skip
    methods = list(dict.fromkeys(r["method"] for r in rows))
    summary = {
        "budget_bytes_per_volume": budget,
        "bytes": accounting,
        "definitions": {
            "psnr": "10 log10(1 / MSE) on data normalised to [0, 1] per variable (MAX = 1, the paper's)",
            "psnr_range": "20 log10(range) - 10 log10(MSE), range of the volume itself (SZ's definition)",
            "ratio": "raw float32 bytes / counted bytes",
            "paper_rows": "wavelet rows named <wavelet>-paper count coefficient values only, as the paper's "
            "'7 % of coefficients kept'; every other row counts every byte needed to decode",
            "compress_mvox_s": "baselines: one encode at the knob that matched the bytes (the search "
            "excluded); autoencoder: the encode stage's wall time over all voxels",
            "candidates": "methods candidate-<codec>: a codec encode.codec auto tried and did not keep, "
            "encoded over the whole dataset with the same config, at its own bytes (not the store's)",
            "budget": "each baseline is given the store's bytes over the volumes, the same a volume; the bytes it "
            "leaves unspent on volumes it codes in fewer (constant, mostly empty) are given to its volumes that "
            "filled theirs, coded again at that larger budget (unspent_bytes_given)",
        },
        "methods": [_summarise(rows, m, accounting["raw_bytes"], labels, voxels) for m in methods],
    }
    summary["store_method"] = inp.store.method
    # the baselines whose bytes unspent on some volumes were given to their others (_rebalanced)
    summary["unspent_bytes_given"] = {m: {"volumes": len(got), "budget": int(np.mean([r["budget"] for r in got]))}
                                      for m in methods
                                      if (got := [r for r in rows if r["method"] == m and "budget" in r])}  # fmt: skip
    summary["candidates"] = [m for m in methods if m.startswith(CANDIDATE)]
    real = [s for s in summary["methods"] if s["method"] != inp.store.method and not s["method"].endswith("-paper")
            and not s["method"].startswith(CANDIDATE)]  # fmt: skip
    wavelets = [s for s in real if s["method"] in mcfg["wavelets"]]
    summary["best_wavelet"] = max(wavelets, key=lambda s: s["mean_psnr"] or -math.inf)["method"]
    summary["best_baseline"] = max(real, key=lambda s: s["mean_psnr"] or -math.inf)["method"]
    ae = summary["methods"][0]
    summary["store_beats_every_wavelet"] = all(
        (ae["mean_psnr"] or -math.inf) > (s["mean_psnr"] or -math.inf) for s in wavelets
    )
    summary["store_beats_every_baseline"] = all(
        (ae["mean_psnr"] or -math.inf) > (s["mean_psnr"] or -math.inf) for s in real
    )
    # the names of cvr 0.1's first stores (the autoencoder the only codec), kept for scripts that read them
    summary["autoencoder_beats_every_wavelet"] = summary["store_beats_every_wavelet"]
    summary["autoencoder_beats_every_baseline"] = summary["store_beats_every_baseline"]

    out_dir.mkdir(parents=True, exist_ok=True)
    write_csv(out_dir / "metrics.csv", rows, FIELDS)
    write_json(out_dir / "summary.json", _json_safe(summary))
    plot_psnr(rows, [m for m in methods if not m.endswith("-paper")], inp.names, labels, out_dir / "psnr.png")
    log.info("wrote %s: metrics.csv, summary.json, psnr.png", out_dir)
    return summary


def curve_timesteps(config: dict, t: int) -> list[int]:
    chosen = config["metrics"]["curve"]["timesteps"] or [0, t // 2, t - 1]
    return sorted({i % t for i in chosen if -t <= i < t})


def compute_curve(config: dict, raw_path, stats_path, latent_path, out_dir, summary_path=None) -> dict:
    """PSNR against compression ratio for every baseline, and the autoencoder's point(s)."""
    out_dir = claim_folder(out_dir, "metrics", [raw_path, stats_path, latent_path], METRICS_FILES)
    mcfg = config["metrics"]
    inp = _Inputs(config, raw_path, stats_path, latent_path)
    ratios = sorted(float(r) for r in mcfg["curve"]["ratios"])
    steps = curve_timesteps(config, inp.t)
    window = mcfg["ssim_window"]
    raw_volume_bytes = inp.voxels * 4

    def one_part(part: tuple[int, int, float | None]) -> list[dict]:
        """Volume (i, v)'s rows at one ``target`` ratio (each baseline), or the store's (None)."""
        i, v, target = part
        ref, known = inp.unit(np.asarray(inp.data[i, v]), v), inp.known(i, v)
        if target is None:
            decoded = inp.unit(inp.store.decode_volume(i, v, "original"), v)
            ae_bytes = inp.store.bytes["total_bytes"] / (inp.t * inp.k)
            rows = [{"target_ratio": raw_volume_bytes / ae_bytes, "method": inp.store.method, "bytes": ae_bytes,
                     **error_metrics(ref, decoded, inp.span[v], window, known)}]  # fmt: skip
        else:
            budget = int(raw_volume_bytes / target)
            rows = [{"target_ratio": target, **score_codec(c, ref, budget, inp.span[v], window, known)}
                    for c in build_baselines(mcfg, paper_rows=False)]  # fmt: skip
        for r in rows:
            r.update(timestep=i, variable=inp.names[v], ratio=raw_volume_bytes / r["bytes"])
        return rows

    # a task a volume and ratio: one timestep of one variable (16 x 1024 x 1024) had kept one core
    # busy alone, where a task a timestep had made three timesteps on two cores two rounds of work
    parts = [(i, v, target) for i in steps for v in range(inp.k) for target in [None, *ratios]]
    rows = [r for part in map_timesteps(one_part, parts, config, desc="curve", unit="part") for r in part]
    labels = {inp.store.method: inp.store.label, **{c.name: c.label for c in build_baselines(mcfg, paper_rows=False)}}
    points = []
    for method in dict.fromkeys(r["method"] for r in rows):
        for target in dict.fromkeys(r["target_ratio"] for r in rows if r["method"] == method):
            mine = [r for r in rows if r["method"] == method and r["target_ratio"] == target]
            total = sum(r["bytes"] for r in mine)
            points.append({
                "method": method, "label": labels.get(method, method), "target_ratio": target,
                "ratio": raw_volume_bytes * len(mine) / total, "mean_psnr": mean_psnr(r["psnr"] for r in mine),
                "mean_ssim": _mean(r.get("ssim") for r in mine),
                "max_abs_error": max(r["max_abs_error"] for r in mine),
            })  # fmt: skip
    result = {
        "timesteps": steps,
        "ratios": ratios,
        "points": points,
        "autoencoder_note": "one rate: the store holds one encoding; encode at other encode.target_ratio "
        "values (bench/rate_distortion.py does) for more points",
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    keys = ["timestep", "variable", "method", "target_ratio", "bytes", "ratio", "psnr", "psnr_range", "ssim",
            "max_abs_error"]  # fmt: skip
    write_csv(out_dir / "rate_distortion.csv", rows, keys)
    write_json(out_dir / "rate_distortion.json", _json_safe(result))
    plot_curve(result, out_dir / "rate_distortion.png")
    log.info("wrote %s: rate_distortion.csv, .json, .png (%d timesteps x %d ratios)",
             out_dir, len(steps), len(ratios))  # fmt: skip
    return result


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        return _json_safe(obj.item())
    return obj


__all__ = ["candidate_path", "candidate_rows", "compute_curve", "compute_metrics", "metrics_block", "metrics_gather",
           "score_codec", "unkept_candidates"]
