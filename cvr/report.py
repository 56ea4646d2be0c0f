"""A self-contained HTML report of one dataset's results (``cvr report``).

Reads what the stages wrote under ``results/{dataset}/`` and embeds every figure, so the
file can be mailed or archived alone. ``snakemake --report`` gives the workflow's own
report beside it, with a caption per figure.
"""

from __future__ import annotations

import base64
import collections
import html
import logging
import math
import pickle
import zipfile
from pathlib import Path

from cvr import __version__, layout
from cvr.errors import CvrError
from cvr.formats.latent import LatentStore
from cvr.formats.raw import declared_phrase, suspect_phrase
from cvr.metadata import with_units
from cvr.outputs import HTML_GENERATOR, atomic_path, read_json
from cvr.plots import timesteps_of

log = logging.getLogger("cvr")


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    mime = "image/gif" if path.suffix.lower() == ".gif" else "image/png"
    return f'<img alt="{html.escape(alt)}" src="data:{mime};base64,{data}">'


def _fmt(v, digits=3):
    """A figure for a table; None or infinite (a PSNR of values decoded exactly) as "lossless"."""
    if v is None:
        return "lossless"
    if isinstance(v, float):
        return f"{v:.{digits}f}" if math.isfinite(v) else "lossless"
    return html.escape(str(v))


def _row(m: dict) -> str:
    tput = "" if m.get("compress_mvox_s") is None else f"{m['compress_mvox_s']:.1f}"
    dput = "" if m.get("decompress_mvox_s") is None else f"{m['decompress_mvox_s']:.1f}"
    ssim = "" if m.get("mean_ssim") is None else f"{m['mean_ssim']:.4f}"
    return (f"<tr><th>{html.escape(m['label'])} <small>({html.escape(m['method'])})</small></th>"
            f"<td>{m['bytes']:,}</td><td>{m['ratio']:.2f}</td><td>{m.get('bits_per_value', 0):.3f}</td>"
            f"<td>{_fmt(m['mean_psnr'], 2)}</td><td>{_fmt(m['min_psnr'], 2)}</td>"
            f"<td>{_fmt(m.get('mean_psnr_range'), 2)}</td><td>{ssim}</td><td>{_fmt(m['max_abs_error'])}</td>"
            f"<td>{m.get('max_abs_error_original', 0):.4g}</td><td>{tput}</td><td>{dput}</td></tr>")  # fmt: skip


_HEAD = ("<tr><th>method</th><th>bytes</th><th>ratio</th><th>bits/value</th><th>mean PSNR (dB)</th>"
         "<th>min PSNR (dB)</th><th>mean PSNR, range (dB)</th><th>mean SSIM</th><th>max abs error</th>"
         "<th>max abs error, original units</th><th>compress Mvox/s</th><th>decompress Mvox/s</th></tr>")  # fmt: skip


def _quality_tables(summary: dict) -> list[str]:
    methods = summary["methods"]
    mine = html.escape(methods[0]["label"])
    real = [m for m in methods if not m["method"].endswith("-paper")]
    paper = [m for m in methods if m["method"].endswith("-paper")]
    parts = [
        "<h2>Quality at equal bytes</h2>",
        f"<p>Every method is given the bytes per volume of cvr's store ({mine}, the first row) and counts "
        "everything it needs to decode: SZ3's, SPERR's and ZFP's streams, the wavelets' coefficient values and "
        "positions, the store's latents or streams (and residuals, when error-bounded) and its share of the network's "
        "weights. "
        "PSNR = 10 log10(1/MSE) on data normalised to [0, 1] per variable (MAX = 1, the paper's); the range "
        "PSNR uses each volume's own value range (SZ's definition). Compress throughput is one encode at the "
        "knob that met the bytes (the store's: its encode stage).</p><table>", _HEAD,
    ]  # fmt: skip
    parts += [_row(m) for m in real]
    parts.append("</table>")
    budget = methods[0]["bytes"]
    short = [m for m in real[1:] if m["bytes"] < 0.9 * budget and not m["method"].startswith("candidate-")]
    if short:
        parts.append("<p>Each method is given at most the store's bytes; "
                     + ", ".join(f"{html.escape(m['label'])} ({m['bytes']:,} B)" for m in short)
                     + " reached its finest setting (or no larger stream fit) with fewer, so its row is at its own "
                     "bytes, not the store's.</p>")  # fmt: skip
    given = summary.get("unspent_bytes_given") or {}
    if given:
        label = {m["method"]: m["label"] for m in methods}
        parts.append("<p>Bytes a method left unspent on volumes it codes in fewer (a constant or mostly empty "
                     "one) were given to its volumes that filled theirs, so that it is scored at the store's total "
                     "bytes, as the store spends its own where the data needs them: "
                     + ", ".join(f"{html.escape(label.get(m, m))} ({g['volumes']} volumes at {g['budget']:,} B)"
                                 for m, g in given.items()) + ".</p>")  # fmt: skip
    if summary.get("candidates"):
        parts.append("<p>Rows marked <i>candidate, not kept</i>: the codec encode tried and did not choose, "
                     "encoded over the whole dataset with the same config and scored on every volume; it is at "
                     "its own bytes (its ratio column), not the store's.</p>")  # fmt: skip
    if paper:
        parts += [
            "<h3>The paper's count of the wavelets' bytes</h3><p>The paper's Table 3 keeps \"7 % of "
            "coefficients\": it counts the kept values only, the positions free. These rows are scored that "
            "way, at the same count as the store; no real file could be this small.</p><table>", _HEAD,
        ]  # fmt: skip
        parts += [_row(m) for m in paper]
        parts.append("</table>")
    variables = list(methods[0]["mean_psnr_per_variable"])
    parts.append("<h3>Mean PSNR (dB) per variable</h3><table><tr><th>method</th>")
    parts.extend(f"<th>{html.escape(v)}</th>" for v in variables)
    parts.append("</tr>")
    for m in real:
        cells = "".join(f"<td>{_fmt(m['mean_psnr_per_variable'][v], 2)}</td>" for v in variables)
        parts.append(f"<tr><th>{html.escape(m['label'])}</th>{cells}</tr>")
    verdict = "beats" if summary.get("store_beats_every_wavelet", summary.get("autoencoder_beats_every_wavelet")) \
        else "does not beat"
    best = next(m for m in real if m["method"] == summary.get("best_baseline", summary["best_wavelet"]))
    parts.append(f"</table><p>Here {mine} <b>{verdict}</b> every wavelet in mean PSNR; the best "
                 f"baseline is {html.escape(best['label'])} at {_fmt(best['mean_psnr'], 2)} dB.</p>")  # fmt: skip
    return parts


def _curve_table(curve: dict) -> list[str]:
    ratios = curve["ratios"]
    parts = [f"<h3>Rate-distortion: mean PSNR (dB) at each ratio, {timesteps_of(curve['timesteps'])}</h3>"
             "<table><tr><th>method</th>"]  # fmt: skip
    parts.extend(f"<th>{r:g}:1</th>" for r in ratios)
    parts.append("</tr>")
    for method in dict.fromkeys(p["method"] for p in curve["points"]):
        pts = {p["target_ratio"]: p for p in curve["points"] if p["method"] == method}
        label = next(iter(pts.values()))["label"]
        if len(pts) == 1 and next(iter(pts)) not in ratios:
            p = next(iter(pts.values()))
            cells = f"<td colspan='{len(ratios)}'>{_fmt(p['mean_psnr'], 2)} dB at {p['ratio']:.2f}:1 " \
                    f"({html.escape(curve['autoencoder_note'])})</td>"  # fmt: skip
        else:
            cells = "".join(f"<td>{_fmt(pts[r]['mean_psnr'], 2) if r in pts else ''}"
                            f"<br><small>{pts[r]['ratio']:.1f}:1</small></td>" for r in ratios)  # fmt: skip
        parts.append(f"<tr><th>{html.escape(label)}</th>{cells}</tr>")
    parts.append("</table>")
    return parts


def _choice(attrs: dict) -> list[str]:
    """How encode chose the codec: each candidate's figures on the sample."""
    choice = (attrs.get("codec") or {}).get("choice") or {}
    candidates = choice.get("candidates")
    if not candidates:
        return []
    rows = "".join(f"<tr><th>{html.escape(c['label'])}{' (chosen)' if c['codec'] == choice['chosen'] else ''}"
                   f"</th><td>{c['sample_psnr']:.2f}</td><td>{c['estimated_ratio']:.2f}:1</td></tr>"
                   for c in candidates)  # fmt: skip
    sampled = ""
    for c in candidates:  # the timesteps and boxes corrected SZ3 was judged on (stores since its sample was recorded)
        if (sample := c.get("sample")) and sample.get("timesteps"):
            sampled = (f" {html.escape(c['label'])}'s sample: {sample['blocks']} pieces of "
                       f"{'x'.join(map(str, sample['box']))} voxels at {len(sample['timesteps'])} of "
                       f"{attrs['shape'][0]} timesteps, {100 * sample['fraction']:.1f} % of the data.")  # fmt: skip
    aim = f" at {choice['target_ratio']:g}:1" if choice.get("target_ratio") else ""
    return [f"<h2>Codec</h2><p>Chosen by {html.escape(choice['mode'])} ({html.escape(choice.get('rate', ''))}{aim}) "
            f"on a sample of the dataset.{sampled}</p><table><tr><th>candidate</th><th>sample PSNR (dB)</th>"
            f"<th>estimated ratio</th></tr>{rows}</table>"]  # fmt: skip


class _SummaryUnpickler(pickle.Unpickler):
    """model.pt's pickle read without torch: its tensors become None (the summary holds none),
    and nothing but torch's own rebuild functions and OrderedDict is looked up."""

    def find_class(self, module: str, name: str):
        if module == "collections" and name == "OrderedDict":
            return collections.OrderedDict
        if module == "torch" or module.startswith("torch."):
            return _nothing
        raise pickle.UnpicklingError(f"{module}.{name} is not part of a cvr model file")

    def persistent_load(self, pid):
        return None


def _nothing(*args, **kwargs) -> None:
    return None


def read_summary(path) -> dict:
    """The ``summary`` a model.pt (``torch.save``'s zip) holds, read without importing torch
    (3 s a process): the report describes training, it runs no network."""
    with zipfile.ZipFile(path) as archive:
        name = next(n for n in archive.namelist() if n.endswith("/data.pkl") or n == "data.pkl")
        with archive.open(name) as f:
            saved = _SummaryUnpickler(f).load()
    summary = saved.get("summary", {}) if isinstance(saved, dict) else {}
    return summary if isinstance(summary, dict) else {}


def _training_summary(model_path: Path) -> dict:
    """The autoencoder's training summary from model.pt, where the store holds none (another codec was chosen)."""
    if not model_path.is_file():
        return {}
    try:
        return read_summary(model_path)
    except Exception:  # the report only describes it; a damaged model.pt is encode's and train's to refuse
        return {}


def _training_line(training: dict) -> str:
    """What stopped training and whether it had more to give, in a sentence or two."""
    if not training:
        return "No training summary was found."
    how = f"random {'x'.join(map(str, training['crop']))} crops" if training.get("crop") else "whole slices"
    epochs = f" ({training['epochs']:.2f} epochs of the data)" if training.get("epochs") is not None else ""
    reason = str(training.get("stop_reason", "?"))
    by = f"the {reason}" if reason.endswith("budget") else reason  # "the step budget"; "validation MSE stopped ..."
    line = (f"{training.get('steps', '?')} steps of {training.get('batch_size', '?')} {how}{epochs} in "
            f"{training.get('elapsed_s', '?')} s on {training.get('device', '?')} ({training.get('precision', '?')}); "
            f"stopped by {by}.")
    if training.get("cut_by_wall_time"):
        from cvr.models.summary import cut_sentence

        return line[:-1] + "; it " + cut_sentence(training) + "."
    falling = training.get("val_mse_still_falling")
    if falling is not None:
        fall = 100 * training.get("val_mse_fall_last_quarter", 0.0)
        line += (f" The validation MSE was still falling ({fall:.1f} % lower over the last quarter of the "
                 "evaluations): a larger budget would give a better model." if falling else
                 f" The validation MSE had levelled off ({fall:.1f} % lower over the last quarter of the evaluations).")
    return line


def _figures(where: dict, root: Path, training: dict, method: str = "autoencoder") -> list[str]:
    """The plots with their captions, then the previews, animations and learned filters."""
    parts: list[str] = []
    figures = [
        (where["psnr_plot"], "PSNR against timestep per variable, one line per method.",
         [where["metrics_table"], where["summary"]]),
        (where["curve_plot"], "Rate-distortion: mean PSNR against compression ratio for "
         "every baseline; cvr's store is the one point it holds.", [where["curve_table"], where["curve"]]),
        (where["comparison"], "Volume renderings of an intermediate timestep from the original, "
         "the best wavelet and cvr's store at equal bytes, with the transfer function.", [where["summary"]]),
        (where["training_plot"], "Training: validation PSNR and training loss against step. "
         + _training_line(training), [where["train_log"]]),
    ]  # fmt: skip
    for path, caption, data in figures:
        if path.is_file():
            links = ", ".join(f"<a href='{html.escape(str(p.relative_to(root)))}'>{html.escape(p.name)}</a>"
                              for p in data if p.is_file())  # fmt: skip
            data_note = f" Data: {links}." if links else ""
            parts.append(f"<figure>{_img(path, path.name)}<figcaption>{html.escape(caption)}{data_note}"
                         "</figcaption></figure>")  # fmt: skip
    previews = sorted((where["previews"]).glob("*.png"))
    if previews:
        parts.append("<h2>Previews from latent.zarr</h2><div>")
        for p in previews:
            parts.append(f"<figure style='display:inline-block;width:32%'>{_img(p, p.name)}"
                         f"<figcaption>{html.escape(p.stem)}</figcaption></figure>")  # fmt: skip
        parts.append("</div>")
    animations = sorted((where["animations"]).glob("*.gif"))
    if animations:
        parts.append("<h2>Over time</h2><div>")
        for p in animations:
            parts.append(f"<figure style='display:inline-block;width:32%'>{_img(p, p.name)}"
                         f"<figcaption>{html.escape(p.stem)}: every timestep, decoded from latent.zarr"
                         "</figcaption></figure>")  # fmt: skip
        parts.append("</div>")
    filters = sorted((where["filters"]).glob("layer*.png"))
    if filters:
        unkept = ("" if method == "autoencoder" else " The store was not coded by the autoencoder (its codec is "
                  f"{html.escape(method)}): these are the filters of the autoencoder trained as encode's other "
                  "candidate, which decodes nothing in this store.")  # fmt: skip
        parts.append("<h2>Learned filters (the paper's Fig. 7)</h2><p>For each filter of the autoencoder "
                     "encoder's first convolution layers, the input that maximises its mean response (regularised "
                     f"gradient ascent from noise); each tile scaled to its own range.{unkept}</p><div>")  # fmt: skip
        for p in filters:
            parts.append(f"<figure style='display:inline-block;width:32%'>{_img(p, p.name)}</figure>")
        parts.append("</div>")
    return parts


def _time_table(attrs: dict) -> list[str]:
    """What coding streams from the timesteps before them saved, per variable (format 9 on)."""
    timed = (attrs.get("codec") or {}).get("temporal") or {}
    per = timed.get("per_variable") or {}
    if not per:
        return []
    bounded = (attrs["codec"].get("allocation") or {}).get("kind") in ("bound", "one", "shared")
    if bounded:  # the quality is the bound's: time saves bytes
        head = "<th>bytes</th><th>without time</th><th>saved</th>"
        rows = "".join(f"<tr><th>{html.escape(name)}</th><td>{v['bytes']:,} B</td><td>{v['bytes_without_time']:,} B"
                       f"</td><td>{100 * (1 - v['bytes'] / max(1, v['bytes_without_time'])):.1f} %</td></tr>"
                       for name, v in per.items())  # fmt: skip
        how = "each stream's bytes within its bound, against the stream coded on its own"
    else:  # the bytes are the budget's: time brings the values nearer the data
        head = "<th>bytes</th><th>PSNR gained</th>"
        rows = "".join(f"<tr><th>{html.escape(name)}</th><td>{v['bytes']:,} B</td>"
                       f"<td>{v['db_gained']:+.2f} dB</td></tr>" for name, v in per.items())  # fmt: skip
        how = "the PSNR gained at each stream's bytes, against the stream coded on its own"
    every = int(timed.get("keyframe_every", 1))
    return [f"<h2>Time</h2><p>{timed.get('predicted_streams', 0)} of {timed.get('streams', 0)} streams are coded "
            f"from the timesteps before them or on either side (a keyframe every {every} timesteps, so decoding "
            f"one timestep decodes at most {max(0, every - 1)} others); what that saved per variable ({how}):</p>"
            f"<table><tr><th>variable</th>{head}</tr>{rows}</table>"]


def _suspected_missing(attrs: dict) -> list[str]:
    """A warning, first thing, where ingest found a value that looks like a mark of missing data
    that the config did not name (cvr.ingest.suspected_missing): the store's errors and PSNR are
    then measured against a range it sets."""
    found = (attrs.get("provenance") or {}).get("suspected_missing_value") or {}
    items = [html.escape(suspect_phrase(name, s)) for name, s in found.items()]
    if not items:
        return []
    return [f"<p style='border:2px solid #c60;padding:6px'><b>Check the input:</b> {'; '.join(items)}. If such "
            "a value marks missing data (land, masked cells), name it in <code>input.missing_value</code> and "
            "run again: as data it sets the range that every error, bound and PSNR below is measured against, "
            "and the variable's other values may come back as one.</p>"]


def _missing_data(attrs: dict) -> list[str]:
    """What the source marked as missing (input.missing_value, the files' own _FillValue), where it
    did: those voxels decode as NaN, and the errors below are of the others."""
    nonfinite = attrs.get("nonfinite") or {}
    said = []
    if nonfinite.get("missing_value"):
        said.append("input.missing_value " + ", ".join(f"{v:g}" for v in nonfinite["missing_value"]))
    said += [f"{name}: the files' {declared_phrase(marks)}" for name, marks in
             (nonfinite.get("declared_missing") or {}).items()]  # fmt: skip
    if not said:
        return []
    return [f"<p><b>Missing data</b> ({html.escape('; '.join(said))}): those voxels decode as NaN, and every "
            "error, PSNR and SSIM below is of the voxels the source had a value at.</p>"]


def write_report(dataset_dir: str | Path, out: str | Path) -> Path:
    where = layout.under(dataset_dir)
    summary = read_json(where["summary"], "metrics summary")
    if not (where["latent"]).exists():
        raise CvrError(f"{where['latent']}: latent store not found; run `cvr encode` first.")
    store = LatentStore(where["latent"], device="cpu")  # its seal checked; its codec's reader
    attrs = store.attrs
    b = attrs["bytes"]
    training = attrs.get("training") or _training_summary(where["model"])
    t, k, z, y, x = attrs["shape"]
    named = [with_units(store.metadata, v) for v in store.variables]
    parts = [
        f"<!doctype html><html><head><meta charset='utf-8'>{HTML_GENERATOR}",
        f"<title>cvr report: {html.escape(Path(dataset_dir).name)}</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:4px 8px;text-align:right}"
        "th{background:#f3f3f3}img{max-width:100%}figure{margin:1em 0}"
        "figcaption{color:#555;font-size:90%}</style></head><body>",
        f"<h1>cvr report: {html.escape(Path(dataset_dir).name)}</h1>",
        f"<p>{t} timesteps &times; {k} variables ({html.escape(', '.join(named))}) "
        f"&times; {z}&times;{y}&times;{x} voxels (Z&times;Y&times;X); slices along z; "
        f"codec <code>{html.escape(store.codec_line())}</code>; cvr {__version__}.</p>",
        *_suspected_missing(attrs),
        *_missing_data(attrs),
        *_choice(attrs),
        "<h2>Size</h2><table>",
        f"<tr><th>raw float32</th><td>{b['raw_bytes']:,} B</td></tr>",
        f"<tr><th>latents ({html.escape(b.get('latent_format', 'float32'))})</th><td>{b['latent_bytes']:,} B"
        + (f" (float32 would be {b['float32_latent_bytes']:,} B)" if b.get("latent_format") == "quantized" else "")
        + "</td></tr>",
        *([f"<tr><th>residuals and exact values (error bound "
           f"{attrs['error_bound']['max_abs_error']:g}, {attrs['error_bound']['mode']})</th>"
           f"<td>{b['residual_bytes']:,} B</td></tr>"] if attrs.get("error_bound") else []),
        f"<tr><th>{'decoder' if (attrs.get('model') or not attrs.get('codec')) else 'correction network'} "
        f"weights</th><td>{b['decoder_bytes']:,} B ({b['decoder_parameters']:,} parameters)</td></tr>",
        f"<tr><th>ratio with the decoder's weights</th><td>{b['ratio_with_decoder']:.2f}:1</td></tr>",
        f"<tr><th>ratio without them</th><td>{b['ratio_without_decoder']:.2f}:1</td></tr>",
        *([f"<tr><th>quantization</th><td>step {q['relative_step']:.3g} x channel std, {q['dtype']}, "
           f"chosen by {q['mode']}</td></tr>"] if (q := attrs.get("quantization")) else []),
        "</table>",
    ]
    parts += _time_table(attrs)
    parts += _quality_tables(summary)
    curve_path = where["curve"]
    curve = read_json(curve_path, "rate-distortion points") if curve_path.is_file() else None
    if curve:
        parts += _curve_table(curve)
    parts += _figures(where, Path(dataset_dir), training, store.method)
    parts.append("</body></html>")
    with atomic_path(out, "report") as tmp:
        tmp.write_text("\n".join(parts))
    log.info("wrote %s", out)
    return Path(out)
