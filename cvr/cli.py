"""cvr: compressed volume rendering, one subcommand per stage of the pipeline.

Every stage takes ``--config`` (a YAML file, or an inline JSON mapping as the Snakemake
rules pass it) and paths that default to ``{results}/{dataset}/...`` from that config.
Errors a user can cause print one sentence and exit with status 2.
"""

from __future__ import annotations

import argparse
import errno
import logging
import os
import re
import signal
import sys
import time
from pathlib import Path

from cvr import __version__, layout
from cvr import config as cvr_config
from cvr.errors import CvrError
from cvr.outputs import overwriting

log = logging.getLogger("cvr")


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
    _force(p)
    return p


def _force(p: argparse.ArgumentParser) -> None:
    p.add_argument("--force", action="store_true",
                   help="replace an existing output that cvr did not write (config: overwrite: true)")  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cvr", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"cvr {__version__}")
    parser.add_argument("--log-file", type=Path, help="also write the log to this file")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _stage(sub, "synth", "write the synthetic hydration-like dataset, one .npy per timestep", "out")
    _stage(sub, "ingest", "read the input timesteps into raw.zarr", "out")
    _stage(sub, "normalise", "per-variable min, max, mean, std of raw.zarr", "raw", "out")
    _stage(sub, "train", "train the autoencoder (resumes from its checkpoint)", "raw", "stats", "out")
    p = _stage(sub, "encode", "encode every slice into latent.zarr", "raw", "stats", "model", "out")
    scatter = p.add_argument_group("scatter over blocks of timesteps (the config's blocks)")
    scatter.add_argument("--plan-only", action="store_true", help="rate control only: write the plan JSON to --out")
    scatter.add_argument("--plan", type=Path, help="the plan JSON that --block and --gather share")
    scatter.add_argument("--block", type=int, help="encode block B of the config's blocks into its own store --out")
    scatter.add_argument("--gather", type=Path, nargs="+", metavar="BLOCK_STORE",
                         help="link every block's chunks into latent.zarr (--out) and write its attrs")  # fmt: skip
    p = _stage(sub, "metrics", "errors of the autoencoder, SZ3, ZFP and the wavelets at equal bytes",
               "raw", "stats", "latent", "model", "out")  # fmt: skip
    p.add_argument("--curve", action="store_true",
                   help="the rate-distortion curve instead: every baseline at metrics.curve.ratios")  # fmt: skip
    p.add_argument("--block", type=int, help="the rows of block B of the config's blocks, to a JSON file --out")
    p.add_argument("--gather", type=Path, nargs="+", metavar="BLOCK_JSON",
                   help="the table, summary and plot (to --out) from every block's rows")  # fmt: skip
    _render_parser(sub)
    p = _stage(sub, "filters", "what the encoder's first convolution layers respond to (the paper's Fig. 7)",
               "model", "out")  # fmt: skip
    tf_help = "plot a transfer function, or convert one (e.g. from ParaView) to cvr's JSON"
    t = sub.add_parser("tf", help=tf_help, description=tf_help)
    t.add_argument("source", help="a JSON file (cvr's or a ParaView colour-map export) or a preset name")
    t.add_argument("--plot", type=Path, help="write the colour bar and opacity curve to this PNG")
    t.add_argument("--save", type=Path, help="write it as cvr's JSON to this file")
    _force(t)
    p = _stage(sub, "report", "an HTML report of a dataset's results", "out")
    p.add_argument("--recompute", action="store_true",
                   help="first recompute the metrics, the curve and the comparison from the existing "
                   "raw.zarr and latent.zarr (no training, no encoding); also done when they are missing")  # fmt: skip
    _store_parsers(sub)
    return parser


def _render_parser(sub) -> None:
    p = _stage(sub, "render", "previews from latent.zarr and the original/wavelet/autoencoder "
               "comparison", "latent", "out", "raw", "stats", "summary", "comparison")  # fmt: skip
    which = p.add_mutually_exclusive_group()
    which.add_argument("--no-comparison", action="store_true", help="write the previews only")
    which.add_argument("--comparison-only", action="store_true", help="write the comparison only")
    which.add_argument("--progressive", action="store_true",
                       help="the frames of each progressive pass (render.progressive_strides) to --out")
    which.add_argument("--animation", action="store_true", help="one GIF per variable over time, to --out")
    which.add_argument("--image", action="store_true",
                       help="one PNG (--out) of --timestep and --variable, with the camera options below")
    cam = p.add_argument_group("camera and image (override the config's render section)")
    cam.add_argument("--timestep", type=int, default=None, help="with --image (default: the first)")
    cam.add_argument("--variable", default=None, help="name or index, with --image (default: render.variables[0])")
    cam.add_argument("--azimuth", type=float)
    cam.add_argument("--elevation", type=float)
    cam.add_argument("--zoom", type=float)
    cam.add_argument("--projection", choices=["orthographic", "perspective"])
    cam.add_argument("--fov", type=float, help="perspective field of view, degrees")
    cam.add_argument("--size", type=int, dest="image_size", help="image width in pixels")
    cam.add_argument("--height", type=int, dest="image_height", help="image height (default: square)")
    cam.add_argument("--shading", action=argparse.BooleanOptionalAction, default=None)
    cam.add_argument("--resolution", type=int, help="decode at 1/N resolution")
    cam.add_argument("--transfer-function", dest="transfer_function",
                     help="a JSON file (cvr's or a ParaView export) or a preset name")  # fmt: skip


def _store_parsers(sub) -> None:
    """The commands that take a store: view, info, verify, pack, decode."""
    w = sub.add_parser("view", help="explore latent.zarr in a web browser (a local server)",
                       description="serve a page on localhost that renders from latent.zarr: time slider, "
                       "variables, rotate and zoom, a transfer-function editor")  # fmt: skip
    w.add_argument("latent", type=Path)
    w.add_argument("--port", type=int, default=8765, help="port on 127.0.0.1 (default: %(default)s; 0: any free)")
    w.add_argument("--config", default=None,
                   help="a config whose render section to use (default: the schema's defaults)")  # fmt: skip
    i = sub.add_parser("info", help="what a compressed store holds: codec, variables, shape, bytes, quality, sources",
                       description="what a compressed store holds (its attrs; nothing decoded)")
    i.add_argument("store", type=Path, help="latent.zarr, or a packed .zip")
    i.add_argument("--json", action="store_true", help="as JSON, for scripts")
    v = sub.add_parser("verify", help="read every chunk of a store and check its checksum",
                       description="read every chunk of a store (folder or packed zip) and check its CRC-32C; "
                       "exit 2 naming the first missing or corrupt chunk")  # fmt: skip
    v.add_argument("store", type=Path)
    k = sub.add_parser("pack", help="write a store as one zip file that decode, render and verify read",
                       description="write a store as one zip file (chunks as they are, with a manifest of sizes "
                       "and SHA-256) that cvr decode, render and verify read directly")  # fmt: skip
    k.add_argument("store", type=Path)
    k.add_argument("--out", type=Path, required=True, help="the .zip to write")
    _force(k)
    d = sub.add_parser("decode", help="decode latent.zarr back to .npy, Zarr, NetCDF or VTK in original units",
                       description="Decode latent.zarr; needs nothing but the store.")  # fmt: skip
    d.add_argument("latent", type=Path, help="the latent.zarr store")
    d.add_argument("--out", type=Path, required=True,
                   help="a .npy (one timestep), .zarr, .nc (NetCDF 4, CF) or .pvd (VTK: the .pvd and a folder "
                        "of one .vti a timestep beside it) file")
    d.add_argument("--format", dest="fmt", default=None, choices=["npy", "zarr", "netcdf", "vti"],
                   help="the output's format (default: as its extension says; they must agree)")
    d.add_argument("--timestep", type=int, default=None, help="index of one timestep (default: all)")
    d.add_argument("--device", default="auto", help="auto, cpu or cuda (default: %(default)s)")
    d.add_argument("--fill", action="store_true",
                   help="where the source had NaN or Inf (ingested with input.nonfinite: fill), give the fill "
                   "value instead of restoring them")  # fmt: skip
    _force(d)
    d.add_argument("--precision", default=None, choices=["fp32", "bf16", "auto"],
                   help="decoder arithmetic; auto: bf16 where the device has fast bf16 (default: the store's: fp32 "
                        "for an autoencoder's, the precision its correction was judged in for corrected SZ3)")


def run(args: argparse.Namespace) -> None:
    force = getattr(args, "force", False)
    if args.command in ("decode", "view", "verify", "pack", "tf", "info"):
        with overwriting(force):
            _run_store_command(args)
        return
    cfg = cvr_config.load(args.config)
    with overwriting(force or cfg["overwrite"]):
        _run_stage(args, cfg)


def _run_store_command(args: argparse.Namespace) -> None:
    """The commands that take a store or a file, not a config."""
    if args.command == "decode":
        from cvr.decode import decode

        decode(args.latent, args.out, args.timestep, args.device, args.precision, fill=args.fill, fmt=args.fmt)
        return
    if args.command == "view":
        from cvr.viewer import view

        view(args.latent, cvr_config.load(args.config), args.port)
        return
    if args.command == "info":
        from cvr.info import info

        info(args.store, args.json)
        return
    if args.command == "verify":
        from cvr.integrity import open_group, verify

        verify(args.store)
        _verify_format(args.store, open_group(args.store).attrs.asdict())
        return
    if args.command == "pack":
        from cvr.integrity import pack

        pack(args.store, args.out)
        return
    if args.command == "tf":
        from cvr.plots import transfer_function_plot
        from cvr.transfer_function import TransferFunction

        tf = TransferFunction.load(args.source)
        if not (args.plot or args.save):
            raise CvrError("give --plot PNG, --save JSON or both.")
        if args.save:
            log.info("wrote %s", tf.save(args.save))
        if args.plot:
            log.info("wrote %s", transfer_function_plot(tf, args.plot))


def _synth(args, cfg, path, paths) -> None:
    from cvr import synth

    synth.write(cvr_config.for_stage(cfg, "synth"), path("out", "input"))


def _ingest(args, cfg, path, paths) -> None:
    from cvr.ingest import ingest

    ingest(cvr_config.for_stage(cfg, "ingest"), path("out", "raw"))


def _normalise(args, cfg, path, paths) -> None:
    from cvr.normalise import normalise

    normalise(cvr_config.for_stage(cfg, "normalise"), path("raw", "raw"), path("out", "stats"))


def _train(args, cfg, path, paths) -> None:
    from cvr.train import train

    train(cvr_config.for_stage(cfg, "train"), path("raw", "raw"), path("stats", "stats"), path("out", "model_dir"))


def _encode(args, cfg, path, paths) -> None:
    from cvr import encode

    inputs = (path("raw", "raw"), path("stats", "stats"), path("model", "model"))
    cfg = cvr_config.for_stage(cfg, "encode")
    if args.plan_only:
        encode.encode_plan(cfg, *inputs, args.out or paths["encode_plan"])
    elif args.block is not None or args.gather:
        if args.plan is None or args.out is None:
            raise CvrError("--block and --gather need --plan and --out.")
        if args.gather:
            encode.encode_gather(cfg, *inputs, args.plan, args.gather, args.out)
        else:
            encode.encode_block(cfg, *inputs, args.plan, args.block, args.out)
    else:
        encode.encode(cfg, *inputs, path("out", "latent"))


def _metrics(args, cfg, path, paths) -> None:
    from cvr import metrics

    inputs = (path("raw", "raw"), path("stats", "stats"), path("latent", "latent"))
    cfg = cvr_config.for_stage(cfg, "metrics")
    if args.block is not None:
        if args.out is None:
            raise CvrError("--block needs --out (the block's JSON file).")
        metrics.metrics_block(cfg, *inputs, args.block, args.out)
    elif args.curve:
        metrics.compute_curve(cfg, *inputs, path("out", "metrics"))
    else:
        out = path("out", "metrics")
        stores = metrics.candidate_stores(cfg, *inputs, path("model", "model"), out)
        if args.gather:
            metrics.metrics_gather(cfg, *inputs, args.gather, out, stores)
        else:
            metrics.compute_metrics(cfg, *inputs, out, stores)


def _render(args, cfg, path, paths) -> None:
    from cvr import render

    _camera_overrides(args, cfg)
    latent = path("latent", "latent")
    full, cfg = cfg, cvr_config.for_stage(cfg, "render")
    if args.image:
        if args.out is None or args.out.suffix.lower() != ".png":
            raise CvrError("--image needs --out ending in .png.")
        variable = args.variable if args.variable is not None else cfg["render"]["variables"][0]
        render.render_image(cfg, latent, args.out, args.timestep or 0, variable)
        return
    if args.progressive:
        render.progressive(cfg, latent, path("out", "progressive"))
        return
    if args.animation:
        render.animation(cfg, latent, path("out", "animations"))
        return
    if not args.comparison_only:
        render.previews(cfg, latent, path("out", "previews"))
    if not args.no_comparison:
        render.comparison(cvr_config.for_stage(full, "comparison"), path("raw", "raw"), path("stats", "stats"),
                          latent, path("summary", "summary"), path("comparison", "comparison"))  # fmt: skip


def _filters(args, cfg, path, paths) -> None:
    from cvr.filters import visualise

    visualise(cvr_config.for_stage(cfg, "filters"), path("model", "model"), path("out", "filters"))


def _report(args, cfg, path, paths) -> None:
    from cvr.report import write_report

    if args.recompute or not paths["summary"].exists():
        _regenerate(cfg, paths)
    write_report(cvr_config.dataset_dir(cfg), path("out", "report"))


#: each stage's subcommand and what runs it (``args``, the config, and its paths)
STAGE_COMMANDS = {"synth": _synth, "ingest": _ingest, "normalise": _normalise, "train": _train, "encode": _encode,
                  "metrics": _metrics, "render": _render, "filters": _filters, "report": _report}  # fmt: skip


def _run_stage(args: argparse.Namespace, cfg: dict) -> None:
    """The stages of the pipeline: paths default to the config's results layout."""
    paths = layout.paths(cfg)

    def path(name: str, default: str) -> Path:
        value = getattr(args, name, None)
        return value if value is not None else paths[default]

    STAGE_COMMANDS[args.command](args, cfg, path, paths)


def _verify_format(store: Path, attrs: dict) -> None:
    """After every chunk: the store opens as its format's reader opens it (what decoding refuses,
    verify refuses), and it is a store cvr wrote."""
    if attrs.get("format") == "cvr-latent":
        from cvr.formats.latent import LatentStore

        reader = LatentStore(store, device="cpu")
        reader.check_tables()
        log.info("%s: every array the latent format requires is there, with its shape and type", store)
    elif attrs.get("format") == "cvr-raw" or attrs.get("stage") == "ingest":
        from cvr.formats.raw import open_raw

        open_raw(store)
    elif attrs.get("cvr_output") not in ("decoded", "latent-block"):
        raise CvrError(f"{store}: its chunks are sound, but it is not a store cvr wrote (no cvr format attribute).")


def _regenerate(config: dict, paths: dict) -> None:
    """Metrics, the rate-distortion curve and the comparison again, from the stores on disk."""
    from cvr.metrics import candidate_stores, compute_curve, compute_metrics
    from cvr.render import comparison

    args = (cvr_config.for_stage(config, "metrics"), paths["raw"], paths["stats"], paths["latent"], paths["metrics"])
    compute_metrics(*args, candidate_stores(args[0], *args[1:4], paths["model"], paths["metrics"]))
    compute_curve(*args)
    comparison(cvr_config.for_stage(config, "comparison"), paths["raw"], paths["stats"], paths["latent"],
               paths["summary"], paths["comparison"])  # fmt: skip


CAMERA_KEYS = ("azimuth", "elevation", "zoom", "projection", "fov", "image_size", "image_height", "shading",
               "resolution", "transfer_function")  # fmt: skip


def _camera_overrides(args, cfg: dict) -> None:
    """Options given on the command line replace the config's render keys, validated alike."""
    given = {key: getattr(args, key) for key in CAMERA_KEYS if getattr(args, key) is not None}
    if given:
        cfg["render"].update(given)
        cvr_config.validate(cfg, "command line")


DISK_ERRORS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EIO, errno.ENOENT}


def peak_rss_mb() -> float:
    """This process's peak resident memory, and that of its finished children, in MB (Linux's ru_maxrss)."""
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    children = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return max(own, children) / 1024


#: the first line of a log file cvr wrote (the file handler's format below)
_LOG_LINE = re.compile(rb"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} (DEBUG|INFO|WARNING|ERROR|CRITICAL) ")


def _log_handler(path: Path) -> logging.FileHandler:
    """A handler writing ``path`` anew, refused where that would destroy something that is not a
    log cvr wrote: a folder, a file of a Zarr store, any other existing file."""
    if path.is_dir():
        raise CvrError(f"{path}: is a folder; --log-file takes the path of a file.")
    for folder in [path.parent, *path.parent.parents]:
        if (folder / "zarr.json").is_file() or path.name == "zarr.json":
            raise CvrError(f"{path}: lies inside the Zarr store {folder}; choose a log file outside it.")
    if path.exists() and path.stat().st_size:
        try:
            with open(path, "rb") as f:
                first = f.readline(200)
        except OSError as e:
            raise CvrError(f"{path}: cannot be read to check it is a log ({e.strerror}).") from None
        if not _LOG_LINE.match(first):
            raise CvrError(f"{path}: exists and is not a log cvr wrote; choose another --log-file, or remove it.")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(path, mode="w")
    except OSError as e:
        raise CvrError(f"{path}: cannot write the log file ({e.strerror}).") from None
    return handler


class _FileFormatter(logging.Formatter):
    """The log file's lines: time, level, message; an error's "error: " (the console's
    "cvr: error: ...") is said once there, by its level ("ERROR ...", not "ERROR error: ...")."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        return text.replace(" ERROR error: ", " ERROR ", 1) if record.levelno == logging.ERROR else text


class Terminated(BaseException):
    """Raised in the main thread by SIGTERM (a SLURM job's time limit, ``kill``)."""


def _terminated(signum, frame):
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second SIGTERM ends the process at once
    raise Terminated


def _cut_short(unraisable) -> None:
    """After a signal: an object the signal cut short while it was being made (a library's,
    whose __del__ then fails) would print "Exception ignored ..." with a traceback after the
    one-sentence error; it goes to the log at debug level instead."""
    log.debug("while exiting: %s in %r", unraisable.exc_value, unraisable.object)


def _not_asyncio(record: logging.LogRecord) -> bool:
    """False for asyncio's own records: zarr gathers reads as asyncio tasks, and where one fails
    (a damaged store, which cvr names in one sentence) the others' errors, never awaited, are
    logged with a traceback ("Task exception was never retrieved") when the tasks are freed.
    They still reach a --log-file."""
    return not record.name.startswith("asyncio")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="cvr: %(message)s", stream=sys.stderr, force=True)
    for handler in logging.getLogger().handlers:  # one sentence on the console, nothing else's tracebacks
        handler.addFilter(_not_asyncio)
    usage = logging.getLogger("cvr.usage")  # the log file's last line: what the stage cost
    usage.propagate = False
    if args.log_file:
        try:
            handler = _log_handler(args.log_file)
        except CvrError as e:
            log.error("error: %s", e)
            return 2
        handler.setFormatter(_FileFormatter("%(asctime)s %(levelname)s %(message)s"))
        logging.getLogger().addHandler(handler)
        usage.addHandler(handler)
    start = time.perf_counter()
    signal.signal(signal.SIGTERM, _terminated)  # as Ctrl-C: temporaries removed, one sentence, no traceback
    try:
        run(args)
        usage.info("%s finished in %.1f s; peak memory (RSS) %.0f MB", args.command, time.perf_counter() - start,
                   peak_rss_mb())  # fmt: skip
    except CvrError as e:
        log.error("error: %s", e)
        return 2
    except OSError as e:  # the machine's, not the data's: a full disk, a quota, a read-only or lost mount
        if e.errno not in DISK_ERRORS:
            raise
        out = getattr(args, "out", None)
        where = f"{e.filename}: " if e.filename else f"{out}: while writing it, " if out else ""
        log.error("error: %s%s; nothing was written under the output's name.", where,
                  (e.strerror or os.strerror(e.errno)).lower())  # fmt: skip
        return 2
    except Exception as e:  # zarr's CRC-32C codec on a damaged chunk of a stage's input: ValueError
        if "computed checksum do not match" not in str(e):
            raise
        stores = [str(getattr(args, a)) for a in ("raw", "latent", "store") if getattr(args, a, None)]
        log.error("error: a chunk read from %s is corrupt (its CRC-32C does not match); `cvr verify` names it.",
                  " or ".join(stores) or "an input store")  # fmt: skip
        return 2
    except Terminated:
        log.error("error: terminated (SIGTERM); nothing was written under the output's name.")
        sys.unraisablehook = _cut_short
        return 143
    except KeyboardInterrupt:
        log.error("interrupted")
        sys.unraisablehook = _cut_short
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
