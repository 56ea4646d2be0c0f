"""``cvr encode``: every slice of raw.zarr into latent.zarr, by a store codec of the registry.

One process (:func:`encode`), or on a cluster the plan once (:func:`encode_plan`), one job per
block of timesteps (:func:`encode_block`) and a gather (:func:`encode_gather`), value for value
the same store. The stage knows no codec by name: it asks the registry
(:mod:`cvr.codecs.abc`) for ``encode.codec``'s, or with ``auto`` measures every codec that
takes part on a sample and keeps the best. Before the store gets its final name the codec
decodes it as a reader will and checks it against raw.zarr (``encode.verify``).
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from pathlib import Path

import zarr

from cvr.codecs.abc import (
    Plan,
    StoreCodec,
    Target,
    get_codec,
    log_written,
    registered,
    target_of,
    with_default_target,
    write_store,
)
from cvr.errors import CvrError
from cvr.integrity import open_group, writes_stores
from cvr.outputs import atomic_path, claim, read_json, write_json
from cvr.parallel import block_timesteps

log = logging.getLogger("cvr")

_NOTE = "sample PSNR: mean over a sample of the dataset (MAX = 1); estimated ratio: weights counted"

def _candidate(codec: StoreCodec, body, measure: bool) -> dict | None:
    figures = codec.figures(body, measure=measure)
    return None if figures is None else {"codec": codec.name, **figures}


def _best(candidates: list[dict], target: Target) -> dict:
    """At a PSNR target the highest ratio; else the best PSNR among those that reach the ratio
    (an autoencoder whose weights alone exceed a small dataset's bytes does not), else the
    nearest to it."""
    if target.mode == "target_psnr":
        return max(candidates, key=lambda c: c["estimated_ratio"])
    reach = [c for c in candidates if c["estimated_ratio"] >= 0.98 * target.value]
    return max(reach or candidates, key=(lambda c: c["sample_psnr"]) if reach else (lambda c: c["estimated_ratio"]))


def choose(config: dict, raw_path, stats_path, model_path) -> tuple[Plan, StoreCodec]:
    """The codec (``encode.codec``) and its plan: what every block of an encode shares.

    ``auto`` plans every registered codec that takes part (:attr:`StoreCodec.auto`, under an
    error bound :attr:`StoreCodec.auto_bounded`) on a sample and keeps the best (:func:`_best`).
    Without a target, codecs other than the autoencoder alone aim at :data:`DEFAULT_TARGET_RATIO`.
    """
    config = with_default_target(config)
    ecfg = config["encode"]
    target = target_of(ecfg)
    bounded = target.mode == "error_bound"
    if ecfg["codec"] != "auto":
        codec = get_codec(ecfg["codec"])(config, raw_path, stats_path, model_path)
        body = codec.plan(target)
        one = None if bounded else _candidate(codec, body, measure=False)
        choice = {"mode": "encode.codec", "chosen": codec.name} if one is None else {
            "mode": "encode.codec", "rate": target.mode, "candidates": [one], "note": _NOTE, "chosen": codec.name}
        return Plan(codec.name, body, choice), codec
    taking_part = [cls for cls in registered().values() if (cls.auto_bounded if bounded else cls.auto)]
    if bounded and len(taking_part) == 1:
        codec = taking_part[0](config, raw_path, stats_path, model_path)
        return Plan(codec.name, codec.plan(target), {"mode": "auto, error-bounded", "chosen": codec.name}), codec
    codecs = [cls(config, raw_path, stats_path, model_path) for cls in taking_part]
    bodies = [codec.plan(target) for codec in codecs]
    candidates = [_candidate(codec, body, measure=True) for codec, body in zip(codecs, bodies, strict=True)]
    choice = {"mode": "auto", "rate": target.mode, "candidates": candidates, "note": _NOTE}
    best = _best(candidates, target)
    if target.mode != "target_psnr":
        choice["target_ratio"] = target.value
    choice["chosen"] = best["codec"]
    log.info("encode: codec auto chose %s (%s)", best["label"], "; ".join(
        f"{c['label']}: {c['sample_psnr']:.2f} dB at {c['estimated_ratio']:.2f}:1" for c in candidates))
    i = [c["codec"] for c in candidates].index(best["codec"])
    return Plan(codecs[i].name, bodies[i], choice), codecs[i]


def _codec_of(config: dict, raw_path, stats_path, model_path, plan: Plan, plan_path) -> StoreCodec:
    """The encoder of the codec a plan read from ``plan_path`` names, the plan checked against it."""
    codec = get_codec(plan.codec, "encode plan")(with_default_target(config), raw_path, stats_path, model_path)
    wrong = codec.check_plan(plan.body)
    if wrong:
        raise CvrError(f"{plan_path}: the encode plan does not fit this dataset: {wrong}; write it again "
                       f"with `cvr encode --plan-only`.")  # fmt: skip
    return codec


@writes_stores
def encode(config: dict, raw_path, stats_path, model_path, out) -> dict:
    """Encode every slice of ``raw.zarr`` into ``out`` (latent.zarr); return the byte accounting."""
    out = claim(out, "latent", [raw_path, stats_path, model_path])
    plan, codec = choose(config, raw_path, stats_path, model_path)
    return write_store(codec, plan, out, [raw_path, stats_path, model_path])


def encode_plan(config: dict, raw_path, stats_path, model_path, out) -> dict:
    """The codec and its plan once for the whole dataset, to ``out`` (JSON) for the blocks to share."""
    claim(out, "encode-plan", [raw_path, stats_path, model_path])
    plan = choose(config, raw_path, stats_path, model_path)[0].to_json()
    write_json(out, plan, "encode-plan", [raw_path, stats_path, model_path])
    log.info("wrote %s", out)
    return plan


def _read_plan(plan_path) -> Plan:
    return Plan.from_json(read_json(plan_path, "encode plan"), str(plan_path))


@writes_stores
def encode_block(config: dict, raw_path, stats_path, model_path, plan_path, block: int, out) -> Path:
    """One block of timesteps (``config['blocks']`` of them) into a store of its own chunks."""
    inputs = [raw_path, stats_path, model_path, plan_path]
    out = claim(out, "latent-block", inputs)
    plan = _read_plan(plan_path)
    codec = _codec_of(config, raw_path, stats_path, model_path, plan, plan_path)
    steps = block_timesteps(codec.shape[0], config["blocks"], block)
    with atomic_path(out, "latent-block", inputs) as tmp:
        start = time.perf_counter()
        written = codec.write(tmp, plan.body, steps)
        zarr.open_group(tmp, mode="r+").attrs.update({"cvr_output": "latent-block", "block": {
            "index": block, "timesteps": [steps.start, steps.stop], "written": written,
            "seconds": time.perf_counter() - start}})  # fmt: skip
    log.info("wrote %s: timesteps %d..%d", out, steps.start, steps.stop - 1)
    return out


def _link_tree(src: Path, dst: Path) -> None:
    """Hard-link (or copy, across file systems) every chunk file under ``src`` to ``dst``."""
    for path in src.rglob("*"):
        if path.is_file() and not (path.name == "zarr.json" and path.parent == src):
            target = dst / path.relative_to(src)
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(path, target)
            except OSError:
                shutil.copy2(path, target)


@writes_stores
def encode_gather(config: dict, raw_path, stats_path, model_path, plan_path, block_paths, out) -> dict:
    """latent.zarr from the blocks: their chunk files linked in (the arrays the codec names), then
    what the codec's finish writes of a complete store."""
    inputs = [raw_path, stats_path, model_path, plan_path, *block_paths]
    out = claim(out, "latent", inputs)
    plan = _read_plan(plan_path)
    codec = _codec_of(config, raw_path, stats_path, model_path, plan, plan_path)
    infos = [open_group(p).attrs["block"] for p in block_paths]
    covered = sorted(t for info in infos for t in range(*info["timesteps"]))
    if covered != list(range(codec.shape[0])):
        raise CvrError(f"{out}: the blocks cover timesteps {covered}, not 0..{codec.shape[0] - 1} once each.")
    merged = codec.merge([info["written"] for info in infos])
    with atomic_path(out, "latent", inputs) as tmp:
        codec.create(tmp, plan.body, merged)
        arrays = codec.block_arrays(plan.body, merged) + (["mask"] if codec.mask is not None else [])
        for path, info in zip(map(Path, block_paths), infos, strict=True):
            widened = codec.gather_block(path, tmp, {**info["written"], "timesteps": info["timesteps"]}, merged)
            for name in arrays[1:] if widened else arrays:  # a block's first array copied, not linked
                _link_tree(path / name, tmp / name)
        accounting = codec.finish(tmp, plan.body, merged, sum(i["seconds"] for i in infos), plan.choice)
    log_written(out, accounting)
    return accounting
