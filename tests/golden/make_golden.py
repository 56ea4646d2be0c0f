"""Write tests/golden/latent_v<N>.zarr and the values it decodes to (run once per format version).

Format 4's store and later ones are of data with NaN and Inf (ingested with
``input.nonfinite: fill``), so they also pin the mask that puts them back. Format 5's is of
its new codec, SZ3 with a learned correction (the correction kept); format 6's the same
config, where each stream says whether the correction is added (array sz3_corrected),
written by this script as it is now; format 4's was written by the commit before (an
autoencoder's store). Format 7 (chunks sealed) has one store of each codec:
``make_golden.py`` and ``make_golden.py autoencoder`` (``latent_v7_autoencoder.zarr``).
Format 8's (each stream its own base codec, array stream_base) is the same config with the
default bases: two of its streams are SZ3's, two SPERR's. Format 9's (a stream coded from the
timesteps before it, arrays stream_pred and stream_coef) is the same config over three
timesteps, the second and third the first drifted a little (scaled, shifted, a fraction of
the next timestep's change mixed in), so that they have streams predicted from the ones before.
Format 10's (each stream a float32 array whose Zarr codec names its base, cvr.codecs.zarr_codec;
predictions of 16 terms from up to four timesteps before) is format 9's config over five
timesteps, drifted the same way, so that it has streams predicted from three and four before.
Format 11's (a predicted stream's history moved by its motion, array stream_motion) is format
10's config, each timestep also moved one voxel along x from the one before, so that it has
streams predicted from a moved history. Format 12's (a group coded in a pyramid, each stream
predicted from the coded timesteps nearest it on either side, array stream_refs) is format 11's
config: its five timesteps are coded 0, 4, 2, 1, 3, so that it has streams predicted from
timesteps after them. Format 13's (a group open to the next group's keyframe) is format 12's config over nine
timesteps with a keyframe every 4: the groups 0 to 3 and 4 to 7 may be coded in a pyramid
between their keyframe and the next (0, 4, 2, 1, 3: 4 coded on its own by its group), and the
second is, so that it has streams predicted from the next group's keyframe.

A later cvr must decode this store to these values: the golden test guards the format.
Do not regenerate an existing version's fixture; a new format version adds its own.

    .venv/bin/python tests/golden/make_golden.py [autoencoder]
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from cvr import config as cvr_config  # noqa: E402
from cvr import synth, synthetic  # noqa: E402
from cvr.encode import encode  # noqa: E402
from cvr.formats.latent import FORMAT_VERSION, LatentStore  # noqa: E402
from cvr.ingest import ingest  # noqa: E402
from cvr.normalise import normalise  # noqa: E402
from cvr.train import train  # noqa: E402


def main(codec: str = "corrected-sz3") -> None:
    name = f"latent_v{FORMAT_VERSION}" if codec == "corrected-sz3" else f"latent_v{FORMAT_VERSION}_{codec}"
    out = HERE / f"{name}.zarr"
    if out.exists():
        raise SystemExit(f"{out} exists; a format version's golden store is never rewritten.")
    with tempfile.TemporaryDirectory() as tmp:
        cfg = cvr_config.load({
            "dataset": "golden", "results": tmp,
            "synthetic": {"shape": [8, 16, 24], "variables": 2, "seed": 1,
                          "timesteps": (9 if FORMAT_VERSION >= 13 else 5 if FORMAT_VERSION >= 10 else
                                        3 if FORMAT_VERSION >= 9 else 2)},
            "train": {"batch_size": 4, "max_steps": 20, "eval_every": 10, "precision": "fp32", "device": "cpu"},
            # format 5's new codec, its correction kept (whatever it gains) and judged in fp32, so
            # that every CPU decodes the same values
            "encode": {"codec": codec, "target_ratio": 6, "correction": {
                "channels": 4, "layers": 2, "steps": 200, "min_gain_db": -100, "precision": "fp32"},
                **({"temporal": {"keyframe_every": 4}} if FORMAT_VERSION >= 13 else {})},
        })  # fmt: skip
        d = cvr_config.dataset_dir(cfg)
        synth.write(cfg, d / "input")
        first = np.load(d / "input" / "t0000.npy")
        if FORMAT_VERSION >= 9:  # time-dense: each timestep a small drift of the one before
            for t in range(1, cfg["synthetic"]["timesteps"]):
                step = np.load(d / "input" / f"t{t:04d}.npy")
                drifted = (1 + 0.02 * t) * first + 0.05 * t * (step - first) + 0.01 * t
                if FORMAT_VERSION >= 11:  # travelling: at voxel i what was at i - t along x, the edge repeated
                    drifted = np.take(drifted, np.clip(np.arange(drifted.shape[-1]) - t, 0, drifted.shape[-1] - 1), -1)
                np.save(d / "input" / f"t{t:04d}.npy", drifted.astype(np.float32))
        first[0, 0, 0, :3] = [np.nan, np.inf, -np.inf]
        np.save(d / "input" / "t0000.npy", first)
        cfg = cvr_config.load({**cfg, "synthetic": {**cfg["synthetic"], "enabled": False}, "input": {
            **cfg["input"], "format": "npy", "glob": str(d / "input" / "t*.npy"), "axis_order": "vzyx",
            "rename": {f"var{i}": n for i, n in enumerate(synthetic.variable_names(2))}, "nonfinite": "fill"}})
        ingest(cfg, d / "raw.zarr")
        normalise(cfg, d / "raw.zarr", d / "stats.json")
        train(cfg, d / "raw.zarr", d / "stats.json", d / "model")
        encode(cfg, d / "raw.zarr", d / "stats.json", d / "model" / "model.pt", d / "latent.zarr")
        shutil.copytree(d / "latent.zarr", out)
    store = LatentStore(out, device="cpu")
    np.save(HERE / f"{name}_decoded.npy", np.stack([store.decode_timestep(t) for t in range(store.shape[0])]))
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:])
