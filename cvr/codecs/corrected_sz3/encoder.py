"""SZ3 with a learned correction as a store codec: its plan, writer and finish (after NeurLZ).

The numerics (SZ3's calls, the correction network, its training and its sample) are in
:mod:`cvr.codecs.corrected`; the reader is :class:`cvr.codecs.corrected_sz3.reader.CorrectedSZ3Store`.
See docs/codec.md.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch
import zarr

from cvr.codecs import corrected
from cvr.codecs.abc import StoreCodec, Target, register_codec
from cvr.codecs.context import EncodeContext, chunk_bytes
from cvr.codecs.corrected_sz3.reader import CORRECTED_ARRAY, CorrectedSZ3Store, sz3_array_name
from cvr.device import resolve_precision
from cvr.errors import CvrError
from cvr.formats.latent import store_attrs
from cvr.formats.stats import from_unit, to_unit
from cvr.integrity import ARRAY_CONFIG, with_checksum
from cvr.parallel import map_timesteps
from cvr.progress import progress
from cvr.quality import psnr

log = logging.getLogger("cvr")

#: dB on the sample by which one bound for all, or bytes shared by variable, must beat bytes
#: shared by stream (SZ3's own way, as the baseline spends them) to be chosen over it
PREFER_MARGIN_DB = 0.05


def _nearer(corrected_values: np.ndarray, plain: np.ndarray, original: np.ndarray) -> bool:
    """Whether the correction brings a stream nearer the original than SZ3's own values (squared error)."""
    return bool(np.sum(np.square(corrected_values - original, dtype=np.float64)) <
                np.sum(np.square(plain - original, dtype=np.float64)))  # fmt: skip


@register_codec
class CorrectedSZ3Codec(EncodeContext, StoreCodec):
    """SZ3 per (timestep, variable, slab) and, where it pays, a correction network (cvr.codecs.corrected).

    ``plan`` chooses SZ3's bound (one fraction of each variable's range, or the error bound)
    and trains the network on a sample of the dataset; ``write`` codes timesteps with it;
    ``finish`` adds the weights, the byte accounting and the attrs. A plan is JSON (the
    weights as lists), so that cluster jobs share it as they share the autoencoder's.
    """

    name = corrected.NAME
    label = corrected.LABEL
    reader = CorrectedSZ3Store
    auto_bounded = True  # under an error bound, auto codes SZ3 at the bound (bench/error_bound.py)

    def __init__(self, config: dict, raw_path, stats_path, model_path=None):
        EncodeContext.__init__(self, config, raw_path, stats_path)
        self.settings = config["encode"]["correction"]
        self.slab = corrected.slab_size(self.shape[2:], config["encode"]["slab_voxels"])
        self.slabs = corrected.slabs(self.shape[2], self.slab)
        self.precision = resolve_precision(self.settings["precision"], self.device)
        self.search = bool(config["encode"]["sz3_search"])

    def _sample(self) -> list[corrected.Box]:
        """Pieces of the dataset, about ``correction.sample_voxels`` voxels in all (corrected.sample_boxes)."""
        return corrected.sample_boxes(self.shape, self.slab, int(self.settings["sample_voxels"]),
                                      int(self.settings["crop"]))  # fmt: skip

    def _bound(self, relative: float) -> np.ndarray:
        return relative * self.span.astype(np.float64)

    def plan(self, target: Target) -> dict:
        """The plan for ``target`` (error_bound, target_ratio or target_psnr; see :meth:`plan_for`)."""
        if target.mode == "step":
            raise CvrError("encode.step sets the autoencoder's quantization step; with encode.codec "
                           f"{self.config['encode']['codec']} give target_ratio or target_psnr instead, or set "
                           "encode.codec: autoencoder.")  # fmt: skip
        return self.plan_for(target.mode, target.value)

    def figures(self, plan: dict, measure: bool = True) -> dict:
        return {"label": corrected.LABEL if plan["correction"] else corrected.PLAIN_LABEL,
                "sample_psnr": plan["sample_psnr"], "estimated_ratio": plan["estimated_ratio"],
                "sample": plan["sample"]}  # fmt: skip

    def plan_for(self, mode: str, target: float | None) -> dict:
        """SZ3's bounds and the correction for ``mode``: target_ratio (the ratio to reach, decoder
        weights counted), target_psnr (the mean PSNR to keep) or error_bound (the bound as given).

        Bytes are spent in whichever of three ways gives the sample the higher mean PSNR: one
        bound for all (a fraction of each variable's range), the bytes shared equally among the
        variables, or equally among all streams (each stream its own bound, as the SZ3 baseline
        is given its budget volume by volume); the last alone where the sample is part of the
        dataset."""
        cfg = self.settings
        k = self.shape[1]
        boxes = self._sample()
        originals = [np.stack([np.asarray(self.data[i, v, zs, ys, xs], dtype=np.float32) for v in range(k)])
                     for i, zs, ys, xs in boxes]  # fmt: skip
        fraction = sum(o.size for o in originals) / float(np.prod(self.shape))
        sampled = sorted({i for i, *_ in boxes})
        log.info("encode: the sample: %d pieces of %s voxels at %d of %d timesteps, %.1f %% of the dataset",
                 len(boxes), "x".join(map(str, originals[0].shape[1:])), len(sampled), self.shape[0],
                 100 * fraction)  # fmt: skip
        raw_bytes = 4 * float(np.prod(self.shape))
        n = len(originals)
        # SZ3 codes values in [0, 1], as the SZ3 baseline is given them; an error bound, the values themselves
        space = "original" if mode == "error_bound" else "unit"
        units = [np.stack([to_unit(o[v], self.vmin[v], self.span[v]) for v in range(k)]) for o in originals]
        cache: dict[tuple, bytes] = {}

        def key_of(i: int, v: int, bound: float) -> tuple:
            return (i, v, float(f"{bound:.12g}"))

        def stream(i: int, v: int, bound: float) -> bytes:
            key = key_of(i, v, bound)
            if key not in cache:
                cache[key] = (corrected.sz3_compress(originals[i][v], bound) if space == "original" else
                              corrected.sz3_compress(units[i][v], bound / span_of(v)))  # fmt: skip
            return cache[key]

        def fitted(i: int, v: int, budget: float) -> float:
            """A stream's bound (original units) for the largest stream within ``budget``, as the baseline."""
            blob, e = corrected.fit_best(units[i][v], budget, self.search)
            bound = e * span_of(v)
            cache[key_of(i, v, bound)] = blob
            return bound

        def nbytes(alloc: list[np.ndarray]) -> float:
            """Estimated bytes of the whole dataset's streams, per-block per-variable bounds."""
            return sum(len(stream(i, v, alloc[i][v])) for i in range(n) for v in range(k)) / fraction

        def decoded(alloc: list[np.ndarray]) -> list[np.ndarray]:
            """As the store's reader decodes: SZ3, then from [0, 1] to original units where coded so."""
            out = []
            for i, o in enumerate(originals):
                values = [corrected.sz3_decompress(stream(i, v, alloc[i][v]), o.shape[1:]) for v in range(k)]
                if space == "unit":
                    values = [from_unit(u, self.vmin[v], self.span[v]) for v, u in enumerate(values)]
                out.append(np.stack(values))
            return out

        def mean_psnr(volumes: list[np.ndarray]) -> float:
            values = [psnr(float(np.mean(((d[v].astype(np.float64) - o[v]) / float(self.span[v])) ** 2)))
                      for d, o in zip(volumes, originals, strict=True) for v in range(k)]  # fmt: skip
            return float(np.mean(np.minimum(values, 200.0)))

        def uniform(bound: np.ndarray) -> list[np.ndarray]:
            return [np.asarray(bound, dtype=np.float64)] * n

        def span_of(v: int) -> float:
            return float(self.span[v])

        def allocate(budget: float) -> dict:
            """The best of the three ways to spend ``budget`` (bytes of the whole dataset). Where the
            sample is part of the dataset, bytes per stream alone: a bound found on a part says
            little of the bytes it takes elsewhere (on 16 timesteps of 256^3, one sampled, one bound
            took 1.8 times the budget), while a budget per stream is met by every stream."""
            found = []
            if fraction < 1.0:
                log.info("encode: the sample is %.1f %% of the dataset, so SZ3's bytes are spent per stream",
                         100 * fraction)  # fmt: skip
            else:
                rel = corrected.bisect_bound(lambda e: nbytes(uniform(self._bound(e))), budget, lo, hi)
                found.append({"kind": "one", "bound": self._bound(rel)})
                if k > 1:
                    shared = [corrected.bisect_bound(
                        lambda e, v=v: sum(len(stream(i, v, e * span_of(v))) for i in range(n)), budget / k,
                        lo, hi) * span_of(v) for v in range(k)]  # fmt: skip
                    found.append({"kind": "shared", "bound": np.array(shared)})
            density = budget / float(np.prod(self.shape))  # bytes a voxel
            per_stream = [np.array([fitted(i, v, density * originals[i][v].size) for v in range(k)])
                          for i in range(n)]  # fmt: skip
            found.append({"kind": "stream", "bytes_per_voxel": density, "blocks": per_stream})
            for f in found:
                f["sample"] = f["blocks"] if f["kind"] == "stream" else uniform(f["bound"])
                f["psnr"] = mean_psnr(decoded(f["sample"]))
            # each stream its own bound is what the SZ3 baseline does: another way only where it wins clearly
            best = max(found, key=lambda f: f["psnr"])
            if best["psnr"] < found[-1]["psnr"] + PREFER_MARGIN_DB:
                best = found[-1]
            log.info("encode: SZ3's bytes spent %s (sample PSNR %s)", best["kind"],
                     ", ".join(f"{f['kind']} {f['psnr']:.2f} dB" for f in found))  # fmt: skip
            return {**best, "compared": {f["kind"]: float(f["psnr"]) for f in found}}

        def described(alloc: dict) -> dict:
            out = {"kind": alloc["kind"], **({"compared": alloc["compared"]} if "compared" in alloc else {})}
            if alloc["kind"] == "stream":
                out["bytes_per_voxel"] = float(alloc["bytes_per_voxel"])
            else:
                out["bound"] = [float(b) for b in alloc["bound"]]
            return out

        net_config = {"variables": k, "channels": cfg["channels"], "layers": cfg["layers"]}
        weights = corrected.weight_bytes(net_config)
        lo, hi = 1e-7, 1.0  # fractions of the range; the SZ3 baseline searches up to 1.0 too
        out: dict = {"codec": corrected.NAME, "slab": self.slab, "mode": mode, "target": target, "space": space,
                     "sample": {"blocks": n, "fraction": fraction, "timesteps": sampled,
                                                        "box": list(originals[0].shape[1:])}}  # fmt: skip
        with_net = None
        if mode == "error_bound":  # SZ3 decodes the same everywhere; the margin only covers its float32 check
            alloc0 = {"kind": "bound", "bound": self.bound * (1.0 - 1e-5)}
            alloc0["sample"] = uniform(alloc0["bound"])
        elif mode == "target_ratio":
            budget = raw_bytes / target
            alloc0 = allocate(budget)
            if budget > weights and cfg["enabled"]:
                with_net = allocate(budget - weights)
        else:  # target_psnr: the loosest bound that keeps it, then a looser one with the network
            rel0 = corrected.bisect_bound(lambda e: 0 if mean_psnr(decoded(uniform(self._bound(e)))) >= target else 1,
                                          0.5, lo, hi)  # fmt: skip
            alloc0 = {"kind": "one", "bound": self._bound(rel0)}
            alloc0["sample"] = uniform(alloc0["bound"])
            if cfg["enabled"]:
                with_net = {"kind": "one", "bound": self._bound(rel0 * 1.5)}
                with_net["sample"] = uniform(with_net["bound"])
        bytes0 = nbytes(alloc0["sample"])
        psnr0 = mean_psnr(decoded(alloc0["sample"]))
        out.update(allocation=described(alloc0), correction=None, sample_psnr=psnr0, sample_psnr_sz3=psnr0,
                   estimated_bytes=bytes0, estimated_ratio=raw_bytes / bytes0)  # fmt: skip
        log.info("encode: SZ3 alone: sample PSNR %.2f dB, estimated ratio %.2f:1", psnr0, raw_bytes / bytes0)
        if with_net is None:
            return out
        inputs = decoded(with_net["sample"])
        with progress(total=int(cfg["steps"]), desc="correction", unit="step") as bar:
            net, summary = corrected.train(inputs, originals, self.vmin.astype(np.float32),
                                           self.span.astype(np.float32), with_net["sample"], cfg, self.device,
                                           self.precision, seed=self.config["seed"],
                                           on_step=lambda _: bar.update(1))  # fmt: skip
        # as the writer does (format 6): the correction on the pieces' streams it brings nearer the data alone
        fixed, helped = [], 0
        for d, b, o in zip(inputs, with_net["sample"], originals, strict=True):
            c = self._corrected(net, d, b)
            better = [_nearer(c[v], d[v], o[v]) for v in range(k)]
            fixed.append(np.stack([c[v] if better[v] else d[v] for v in range(k)]))
            helped += sum(better)
        psnr1 = mean_psnr(fixed)
        log.info("encode: the correction brings %d of the sample's %d streams nearer the data", helped, n * k)
        bytes1 = nbytes(with_net["sample"]) + weights
        pays = (psnr1 > psnr0 + cfg["min_gain_db"]) if mode != "target_psnr" else (psnr1 >= target and bytes1 < bytes0)
        log.info("encode: SZ3 with the correction (%d steps, %.0f s): sample PSNR %.2f dB, estimated ratio %.2f:1; "
                 "%s", summary["steps"], summary["seconds"], psnr1, raw_bytes / bytes1,
                 "kept" if pays else "not kept: it does not pay for its weights")  # fmt: skip
        out["tried_correction"] = {"sample_psnr": psnr1, "estimated_ratio": raw_bytes / bytes1,
                                   "sample_streams_corrected": [helped, n * k],
                                   "allocation": described(with_net), "training": summary,
                                   "kept": bool(pays)}  # fmt: skip
        if pays:
            out.update(allocation=described(with_net), sample_psnr=psnr1, estimated_bytes=bytes1,
                       estimated_ratio=raw_bytes / bytes1,
                       correction={"network": net_config, "training": summary,
                                   "weights": {n: w.detach().cpu().float().numpy().tolist()
                                               for n, w in net.state_dict().items()}})  # fmt: skip
        return out

    def _corrected(self, net, volume: np.ndarray, bound: np.ndarray) -> np.ndarray:
        """A sample block corrected slab by slab, exactly as the store's reader will."""
        return corrected.correct(net.for_inference(), volume, self.vmin.astype(np.float32),
                                 self.span.astype(np.float32), bound, self.device, self.precision)  # fmt: skip

    def block_arrays(self, plan: dict, written: dict) -> list[str]:
        return ["sz3", "sz3_bound", CORRECTED_ARRAY]

    def create(self, path: Path, plan: dict | None = None, written: dict | None = None) -> zarr.Group:
        t, k = self.shape[:2]
        group = zarr.open_group(path, mode="w")
        group.create_group("sz3")
        group.create_array("sz3_bound", shape=(t, k, len(self.slabs)), chunks=(1, k, len(self.slabs)),
                           dtype="float64", compressors=self.zstd, dimension_names=("time", "variable", "slab"),
                           config=ARRAY_CONFIG)  # fmt: skip
        # 1 where the correction is added to the stream (it brought that stream nearer the data), 0 where not
        group.create_array(CORRECTED_ARRAY, shape=(t, k, len(self.slabs)), chunks=(1, k, len(self.slabs)),
                           dtype="uint8", compressors=self.zstd, dimension_names=("time", "variable", "slab"),
                           fill_value=0, config=ARRAY_CONFIG)  # fmt: skip
        self.create_mask(group)
        return group

    def _correction_net(self, plan: dict):
        """The plan's correction network as the store's reader will run it (float16-rounded weights), or None."""
        if plan["correction"] is None:
            return None
        net = corrected.CorrectionNet(**plan["correction"]["network"])
        net.load_state_dict({name: torch.tensor(np.array(values, dtype=np.float16).astype(np.float32))
                             for name, values in plan["correction"]["weights"].items()})  # fmt: skip
        return net.to(self.device).eval().for_inference()

    def _worth_correcting(self, net, volume: np.ndarray, blobs: dict, bounds: np.ndarray, space: str) -> np.ndarray:
        """(K, slabs) 1 where the correction brings a stream nearer the original ``volume``, as the
        reader decodes it (SZ3's values of the slab and its halo, the correction within the bound).

        The correction is trained on a sample; on the timesteps it did not see it can move values
        the wrong way (on the 4.3 GB run, trained on timestep 0: +5 to 6 dB there on two variables,
        -4 to -7.5 dB on them at timesteps 8 and 15). So each stream keeps it only where it helps,
        and no stream is farther from the data than SZ3's own values."""
        k, z = volume.shape[:2]
        coded = np.empty(volume.shape, dtype=np.float32)
        for (v, s), blob in blobs.items():
            a, b = self.slabs[s]
            coded[v, a:b] = corrected.sz3_decompress(blob, (b - a, *volume.shape[2:]))
        flags = np.zeros((k, len(self.slabs)), dtype=np.uint8)
        vmin, span = self.vmin.astype(np.float32), self.span.astype(np.float32)
        for s, (a, b) in enumerate(self.slabs):
            lo, hi = max(0, a - net.halo), min(z, b + net.halo)
            fixed = corrected.correct(net, coded[:, lo:hi], vmin, span, bounds[:, s], self.device, self.precision,
                                      unit=space == "unit")[:, a - lo : b - lo]  # fmt: skip
            for v in range(k):
                plain = from_unit(coded[v, a:b], vmin[v], span[v]) if space == "unit" else coded[v, a:b]
                flags[v, s] = _nearer(fixed[v], plain, volume[v, a:b])
        return flags

    def write(self, path: Path, plan: dict, timesteps) -> dict:
        return {"exact_values": self._write_streams(self.create(path), plan, timesteps)}

    def _write_streams(self, group: zarr.Group, plan: dict, timesteps) -> int:
        alloc = plan["allocation"]
        sz3 = group["sz3"]

        def code(volume: np.ndarray, v: int) -> tuple[bytes, float]:
            """The stream of one slab of variable v and its bound in original units."""
            if alloc["kind"] == "bound":  # error-bounded: only the bound matters, so SZ3's smallest stream
                return corrected.sz3_smallest(volume, alloc["bound"][v]), alloc["bound"][v]
            span = float(self.span[v])
            unit = to_unit(volume, self.vmin[v], self.span[v])
            if alloc["kind"] != "stream":
                return corrected.sz3_compress(unit, alloc["bound"][v] / span), alloc["bound"][v]
            blob, e = corrected.fit_best(unit, alloc["bytes_per_voxel"] * volume.size, self.search)
            return blob, e * span

        net = self._correction_net(plan)

        def encode_timestep(i: int) -> int:
            volume = np.asarray(self.data[i], dtype=np.float32)
            if self.mask is not None:
                group["mask"][i] = np.asarray(self.mask[i])
            bounds = np.zeros((self.shape[1], len(self.slabs)))
            blobs = {}
            for v in range(self.shape[1]):
                for s, (a, b) in enumerate(self.slabs):
                    blobs[v, s], bounds[v, s] = code(volume[v, a:b], v)
                    stream = np.frombuffer(blobs[v, s], dtype=np.uint8)
                    sz3.create_array(sz3_array_name(i, v, s).split("/", 1)[1], shape=stream.shape, dtype="uint8",
                                     chunks=stream.shape, compressors=with_checksum(),
                                     config=ARRAY_CONFIG)[...] = stream  # fmt: skip
            group["sz3_bound"][i] = bounds
            group[CORRECTED_ARRAY][i] = (np.zeros(bounds.shape, dtype=np.uint8) if net is None else
                                         self._worth_correcting(net, volume, blobs, bounds, plan["space"]))  # fmt: skip
            return 0

        return int(sum(map_timesteps(encode_timestep, list(timesteps), self.config, desc="encode")))

    def finish(self, path: Path, plan: dict, written: dict, encode_seconds: float, choice: dict) -> dict:
        t, k, z, y, x = self.shape
        group = zarr.open_group(path, mode="r+")
        n_params = 0
        if plan["correction"] is not None:
            weights = group.create_group("correction")
            for name, values in plan["correction"]["weights"].items():
                arr = np.array(values, dtype=np.float16)
                weights.create_array(name, shape=arr.shape, dtype="float16", chunks=arr.shape or (1,),
                                     compressors=with_checksum(), config=ARRAY_CONFIG)[...] = arr  # fmt: skip
                n_params += arr.size
        raw_bytes = 4 * t * k * z * y * x
        stream_bytes = sum(chunk_bytes(path / name) for name in ("sz3", "sz3_bound", CORRECTED_ARRAY))
        accounting = {
            "raw_bytes": raw_bytes, "latent_format": "sz3", "latent_bytes": stream_bytes,
            "decoder_parameters": n_params, "decoder_bytes": 2 * n_params, "total_bytes": stream_bytes + 2 * n_params,
            "ratio_with_decoder": raw_bytes / (stream_bytes + 2 * n_params),
            "ratio_without_decoder": raw_bytes / stream_bytes,
            "note": "latent_bytes: SZ3's streams, their bounds and where the correction is added, as stored "
                    "(CRC-32C included); decoder: the correction network's float16 weights",
        }  # fmt: skip
        self.count_mask(path, accounting)
        raw_attrs = self.raw.attrs.asdict()
        codec = {"name": corrected.NAME, "label": corrected.LABEL if plan["correction"] else corrected.PLAIN_LABEL,
                 "allocation": plan["allocation"], "slab": self.slab, "space": plan["space"],
                 "correction": None if plan["correction"] is None else {
                     "network": plan["correction"]["network"], "training": plan["correction"]["training"],
                     "precision": "bf16" if self.precision == torch.bfloat16 else "fp32",
                     "clamp": "each correction within its stream's SZ3 bound (array sz3_bound), so every value "
                              "within twice that bound",
                     "where": f"added to the streams where array {CORRECTED_ARRAY} holds 1: those it brought nearer "
                              "the data"},
                 "plan": {key: value for key, value in plan.items() if key not in ("correction", "allocation")},
                 "choice": choice}  # fmt: skip
        group.attrs.update(store_attrs(
            model=None, training={}, raw_attrs=raw_attrs, shape=self.shape, pad=None, stats=self.stats,
            span=self.span, accounting=accounting, rate=None, bound=self.bound_attrs(0), masked=self.mask is not None,
            codec=codec, timing={"encode_seconds": encode_seconds,
                                 "encode_mvox_s": t * k * z * y * x / encode_seconds / 1e6,
                                 "device": str(self.device), "dask_workers": self.workers},
        ))  # fmt: skip
        self.seal_and_verify(path)
        return accounting


