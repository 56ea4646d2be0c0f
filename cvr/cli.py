"""cvr: compressed volume rendering, one subcommand per stage of the pipeline.

Every stage takes ``--config`` (a YAML file, or an inline JSON mapping as the Snakemake
rules pass it) and paths that default to ``{results}/{dataset}/...`` from that config.
Errors a user can cause print one sentence and exit with status 2.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from cvr import __version__
from cvr import config as cvr_config
from cvr.errors import CvrError

log = logging.getLogger("cvr")


def _paths(cfg: dict) -> dict[str, Path]:
    d = cvr_config.dataset_dir(cfg)
    return {
        "input": d / "input",
        "raw": d / "raw.zarr",
        "stats": d / "stats.json",
        "model_dir": d / "model",
        "model": d / "model" / "model.pt",
        "latent": d / "latent.zarr",
        "metrics": d / "metrics",
        "summary": d / "metrics" / "summary.json",
        "previews": d / "previews",
        "comparison": d / "comparison.png",
        "report": d / "report.html",
    }


PATH_HELP = {
    "out": "the output",
    "raw": "raw.zarr",
    "stats": "stats.json",
    "model": "model.pt",
    "latent": "latent.zarr",
    "summary": "the metrics summary.json",
    "comparison": "the comparison PNG",
}


def _stage(sub, name: str, help_text: str, *paths: str):
    p = sub.add_parser(name, help=help_text, description=help_text)
    p.add_argument("--config", default="config/config.yaml",
                   help="YAML config file or inline JSON mapping (default: %(default)s)")  # fmt: skip
    for path in paths:
        where = f"path of {PATH_HELP[path]} (default: under {{results}}/{{dataset}}/ of the config)"
        p.add_argument(f"--{path.replace('_', '-')}", dest=path, type=Path, default=None, help=where)
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cvr", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"cvr {__version__}")
    parser.add_argument("--log-file", type=Path, help="also write the log to this file")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _stage(sub, "synth", "write the synthetic hydration-like dataset, one .npy per timestep", "out")
    _stage(sub, "ingest", "read the input timesteps into raw.zarr", "out")
    _stage(sub, "normalise", "per-variable min, max, mean, std of raw.zarr", "raw", "out")
    _stage(sub, "train", "train the autoencoder (resumes from its checkpoint)", "raw", "stats", "out")
    _stage(sub, "encode", "encode every slice into latent.zarr", "raw", "stats", "model", "out")
    p = _stage(sub, "metrics", "errors of the autoencoder, SZ3, ZFP and the wavelets at equal bytes",
               "raw", "stats", "latent", "out")  # fmt: skip
    p.add_argument("--curve", action="store_true",
                   help="the rate-distortion curve instead: every baseline at metrics.curve.ratios")  # fmt: skip
    p = _stage(sub, "render", "previews from latent.zarr and the original/wavelet/autoencoder "
               "comparison", "latent", "out", "raw", "stats", "summary", "comparison")  # fmt: skip
    which = p.add_mutually_exclusive_group()
    which.add_argument("--no-comparison", action="store_true", help="write the previews only")
    which.add_argument("--comparison-only", action="store_true", help="write the comparison only")
    p = _stage(sub, "report", "an HTML report of a dataset's results", "out")
    p.add_argument("--recompute", action="store_true",
                   help="first recompute the metrics, the curve and the comparison from the existing "
                   "raw.zarr and latent.zarr (no training, no encoding); also done when they are missing")  # fmt: skip
    d = sub.add_parser("decode", help="decode latent.zarr back to .npy or Zarr in original units",
                       description="Decode latent.zarr; needs nothing but the store.")  # fmt: skip
    d.add_argument("latent", type=Path, help="the latent.zarr store")
    d.add_argument("--out", type=Path, required=True, help="a .npy (one timestep) or .zarr file")
    d.add_argument("--timestep", type=int, default=None, help="index of one timestep (default: all)")
    d.add_argument("--device", default="auto", help="auto, cpu or cuda (default: %(default)s)")
    d.add_argument("--precision", default="fp32", choices=["fp32", "bf16", "auto"],
                   help="decoder arithmetic; auto: bf16 where the device has fast bf16 (default: %(default)s)")
    return parser


def run(args: argparse.Namespace) -> None:
    if args.command == "decode":
        from cvr.latent import decode

        decode(args.latent, args.out, args.timestep, args.device, args.precision)
        return
    cfg = cvr_config.load(args.config)
    paths = _paths(cfg)

    def path(name: str, default: str) -> Path:
        value = getattr(args, name, None)
        return value if value is not None else paths[default]

    if args.command == "synth":
        from cvr import synth

        synth.write(cfg, path("out", "input"))
    elif args.command == "ingest":
        from cvr.ingest import ingest

        ingest(cfg, path("out", "raw"))
    elif args.command == "normalise":
        from cvr.normalise import normalise

        normalise(cfg, path("raw", "raw"), path("out", "stats"))
    elif args.command == "train":
        from cvr.train import train

        train(cfg, path("raw", "raw"), path("stats", "stats"), path("out", "model_dir"))
    elif args.command == "encode":
        from cvr.latent import encode

        encode(cfg, path("raw", "raw"), path("stats", "stats"), path("model", "model"),
               path("out", "latent"))  # fmt: skip
    elif args.command == "metrics":
        from cvr.metrics import compute_curve, compute_metrics

        stage = compute_curve if args.curve else compute_metrics
        stage(cfg, path("raw", "raw"), path("stats", "stats"), path("latent", "latent"), path("out", "metrics"))
    elif args.command == "render":
        from cvr.render import comparison, previews

        if not args.comparison_only:
            previews(cfg, path("latent", "latent"), path("out", "previews"))
        if not args.no_comparison:
            comparison(cfg, path("raw", "raw"), path("stats", "stats"), path("latent", "latent"),
                       path("summary", "summary"), path("comparison", "comparison"))  # fmt: skip
    elif args.command == "report":
        from cvr.report import regenerate, write_report

        if args.recompute or not paths["summary"].exists():
            regenerate(cfg, paths)
        write_report(cvr_config.dataset_dir(cfg), path("out", "report"))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="cvr: %(message)s", stream=sys.stderr, force=True)
    if args.log_file:
        args.log_file.parent.mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(args.log_file, mode="w")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        logging.getLogger().addHandler(handler)
    try:
        run(args)
    except CvrError as e:
        log.error("error: %s", e)
        return 2
    except KeyboardInterrupt:
        log.error("interrupted")
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
