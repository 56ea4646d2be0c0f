"""The interface of a store codec, the plan it makes, and the registry that names them.

Two kinds of codec live in ``cvr/codecs/``: the baselines (:class:`cvr.codecs.base.Codec`: a
normalised volume to bytes and back, compared at equal bytes), and the codecs of
``latent.zarr`` (:class:`StoreCodec`, one package each: ``cvr/codecs/autoencoder/``,
``cvr/codecs/corrected_sz3/``). A store codec owns, in its package, all of what it is:

- its **plan** (:meth:`StoreCodec.plan`), measured on a sample of the dataset: what every
  block of an encode shares (the autoencoder's quantization, SZ3's bounds and the
  correction's weights), JSON, wrapped in a versioned :class:`Plan`;
- the **one declaration of its arrays** (:meth:`StoreCodec.block_arrays`, and the arrays its
  writer creates in :meth:`StoreCodec.create`): the gather links those of each block;
- its **writer** (:meth:`StoreCodec.write`, then :meth:`StoreCodec.finish` for the attrs and
  what only the whole store holds, the weights);
- its **reader** (:attr:`StoreCodec.reader`, a :class:`cvr.formats.latent.LatentStore`
  subclass, the one class that decodes its arrays).

It registers itself with :func:`register_codec`; ``encode`` (and its ``auto`` choice),
``metrics``' candidates, ``cvr info``, the xarray engine and the reader reach it only
through :func:`get_codec` (numcodecs' ``register_codec``/``get_codec``, CompressAI's model
registry). Adding a codec: a package with its encoder and reader, one line in
:data:`BUILTIN`, a format version, a golden store and the contract tests
(``tests/test_codec_contract.py``, run on every registered codec).
"""

from __future__ import annotations

import abc
import dataclasses
import logging
from pathlib import Path
from typing import Any, ClassVar

import zarr

from cvr.errors import CvrError

#: the version of :class:`Plan`'s JSON (1: ``{"codec", "quantization" | "corrected", "choice"}``
#: as an older cvr wrote ``encode/plan.json``; 2: ``{"plan_version", "codec", "body", "choice"}``)
PLAN_VERSION = 2


@dataclasses.dataclass(frozen=True)
class Target:
    """What the encode aims at: ``mode`` one of step, target_ratio, target_psnr, max_psnr_loss
    (the autoencoder's own rate control) or error_bound; ``value`` the number (None for
    max_psnr_loss and error_bound, whose figures the config holds)."""

    mode: str
    value: float | None = None


@dataclasses.dataclass
class Plan:
    """A codec's plan for a whole dataset and how the codec was chosen: what every block shares."""

    codec: str
    body: Any  # the codec's own JSON (None for float32 latents)
    choice: dict

    def to_json(self) -> dict:
        return {"plan_version": PLAN_VERSION, "codec": self.codec, "body": self.body, "choice": self.choice}

    @classmethod
    def from_json(cls, data: dict, where: str = "encode plan") -> Plan:
        if not isinstance(data, dict) or "codec" not in data:
            raise CvrError(f"{where}: not an encode plan (no codec).")
        version = data.get("plan_version", 1)
        if version == 1:  # an older cvr's: the body under a key of the codec's
            body = data.get("quantization") if "quantization" in data else data.get("corrected")
            return cls(data["codec"], body, data.get("choice") or {})
        if version != PLAN_VERSION:
            raise CvrError(f"{where}: plan version {version} is not one this cvr reads ({PLAN_VERSION}).")
        return cls(data["codec"], data.get("body"), data.get("choice") or {})


class StoreCodec(abc.ABC):
    """A codec of latent.zarr: its plan, arrays, writer and reader (see the module's docstring).

    An instance is the encoder of one dataset (``config``, ``raw.zarr``, ``stats.json`` and,
    for a learned codec, the trained model); the class names its reader.
    """

    #: the codec's name in configs, stores (``codec.name``), plans and the metrics' rows
    name: ClassVar[str]
    #: its label in tables and plots
    label: ClassVar[str]
    #: the :class:`cvr.formats.latent.LatentStore` subclass that decodes its stores
    reader: ClassVar[type]
    #: whether ``encode.codec: auto`` measures it; and whether also under an error bound
    auto: ClassVar[bool] = True
    auto_bounded: ClassVar[bool] = False
    #: whether, named alone with no target in the config, it has a rate control of its own (the
    #: autoencoder's ``max_psnr_loss``); else it aims at encode's default ratio
    own_rate_control: ClassVar[bool] = False

    @abc.abstractmethod
    def __init__(self, config: dict, raw_path, stats_path, model_path=None): ...

    @abc.abstractmethod
    def plan(self, target: Target) -> Any:
        """Measured on a sample of the dataset: the JSON body every block of the encode shares."""

    @abc.abstractmethod
    def figures(self, body: Any) -> dict:
        """The plan's ``sample_psnr`` (dB, MAX = 1) and ``estimated_ratio`` (weights counted),
        and what else the choice records (``label``, ``sample``)."""

    @abc.abstractmethod
    def write(self, path: Path, body: Any, timesteps) -> dict:
        """Create the store's arrays at ``path`` and encode ``timesteps`` into them; what the
        finish (or the gather) needs of it (JSON)."""

    @abc.abstractmethod
    def block_arrays(self, body: Any, written: dict) -> list[str]:
        """The arrays and groups (paths in the store) that a block's writer fills: the gather
        links them from each block into the whole store."""

    @abc.abstractmethod
    def create(self, path: Path, body: Any, written: dict) -> zarr.Group:
        """The store's arrays at ``path``, empty, as :meth:`write` makes them (for the gather)."""

    def check_plan(self, body: Any) -> str | None:
        """What is wrong with a plan read from a file (``encode --plan``) for this dataset, as
        the end of a sentence, or None."""
        return None

    def merge(self, written: list[dict]) -> dict:
        """What the blocks wrote (their :meth:`write` answers, in order), as one would have."""
        return written[0] if written else {}

    def gather_block(self, block: Path, store: Path, written: dict, merged: dict) -> bool:
        """Copy into ``store`` what ``block`` holds that linking cannot give as it is; True if done."""
        return False

    @abc.abstractmethod
    def finish(self, path: Path, body: Any, written: dict, seconds: float, choice: dict) -> dict:
        """What makes ``path`` a complete store: weights, byte accounting, attrs, seal; the accounting."""


#: the store codecs cvr ships, by name, and the package that registers each when imported
#: (on first use, as numcodecs' entry points: the container's reader asks for a codec by name
#: without importing every codec at its top). The order is the order ``auto`` measures them.
BUILTIN = {"autoencoder": "cvr.codecs.autoencoder.encoder", "corrected-sz3": "cvr.codecs.corrected_sz3.encoder"}
#: the reader of each of cvr's store codecs, imported alone where a store is read: a corrected
#: store without a network then reads without torch (its encoder imports torch)
READERS = {"autoencoder": ("cvr.codecs.autoencoder.reader", "AutoencoderStore"),
           "corrected-sz3": ("cvr.codecs.corrected_sz3.reader", "CorrectedSZ3Store")}  # fmt: skip

_REGISTRY: dict[str, type[StoreCodec]] = {}


def register_codec(cls: type[StoreCodec]) -> type[StoreCodec]:
    """Class decorator: ``cls`` under its ``name`` (the one place a codec is listed)."""
    if cls.name in _REGISTRY and _REGISTRY[cls.name] is not cls:
        raise ValueError(f"a store codec named {cls.name!r} is registered already")
    _REGISTRY[cls.name] = cls
    return cls


def registered() -> dict[str, type[StoreCodec]]:
    """Every store codec, by name: cvr's own (:data:`BUILTIN`, in its order), then any other registered."""
    import importlib

    for name, module in BUILTIN.items():
        if name not in _REGISTRY:
            importlib.import_module(module)
    return {**{name: _REGISTRY[name] for name in BUILTIN}, **_REGISTRY}


def reader_of(name: str) -> type | None:
    """The store class that reads codec ``name`` (:data:`READERS` for cvr's own, importing the
    reader alone; else the registered codec's ``reader``), or None where no codec has the name."""
    import importlib

    if name in READERS:
        module, cls = READERS[name]
        return getattr(importlib.import_module(module), cls)
    codec = registered().get(name)
    return None if codec is None else codec.reader


def get_codec(name: str, where: str = "encode.codec") -> type[StoreCodec]:
    """The store codec of ``name``, or one sentence naming those there are."""
    codecs = registered()
    if name not in codecs:
        raise CvrError(f"{where}: no store codec {name!r}; there are {', '.join(codecs)}.")
    return codecs[name]


#: the ratio a codec other than the autoencoder alone aims at where the config names no target
#: (no ``step``, ``target_ratio``, ``target_psnr`` nor ``max_abs_error``): a fixed one, so that
#: one config gives one target on every machine (the autoencoder's own rate control, which
#: ``codec: autoencoder`` keeps, moves with how well the model trained: 64:1 on a CPU with AMX,
#: 103:1 on an AVX2-only one that trained a tenth as many steps in the same minutes)
DEFAULT_TARGET_RATIO = 64.0



def with_default_target(config: dict) -> dict:
    """``config`` with ``encode.target_ratio`` set to :data:`DEFAULT_TARGET_RATIO` where the config
    names no target and its codec has no rate control of its own (:attr:`StoreCodec.own_rate_control`)."""
    ecfg = config["encode"]
    untargeted = all(ecfg[k] is None for k in ("step", "target_ratio", "target_psnr", "max_abs_error"))
    if not untargeted or (ecfg["codec"] != "auto" and get_codec(ecfg["codec"]).own_rate_control):
        return config
    return {**config, "encode": {**ecfg, "target_ratio": DEFAULT_TARGET_RATIO}}


def target_of(encode_config: dict) -> Target:
    """What the ``encode`` section asks for: a bound, or a rate mode and its number."""
    if encode_config["max_abs_error"] is not None:
        return Target("error_bound")
    from cvr import quantize as quantize_mod  # torch's: not imported where a store is only read

    mode = quantize_mod.rate_mode(encode_config)
    return Target(mode, None if mode == "max_psnr_loss" else float(encode_config[mode]))


def write_store(codec: StoreCodec, plan: Plan, out, inputs) -> dict:
    """``codec``'s store of every timestep at ``out`` under ``plan``, written under a temporary
    name and renamed when whole (:func:`cvr.outputs.atomic_path`); its byte accounting. The
    encode stage writes its store so, and the metrics stage the candidates ``auto`` did not keep."""
    import time

    from cvr.integrity import writing
    from cvr.outputs import atomic_path

    with writing(), atomic_path(out, "latent", inputs) as tmp:
        start = time.perf_counter()
        written = codec.write(tmp, plan.body, range(codec.shape[0]))
        accounting = codec.finish(tmp, plan.body, written, time.perf_counter() - start, plan.choice)
    log_written(out, accounting)
    return accounting


def log_written(out: Path, accounting: dict) -> None:
    logging.getLogger("cvr").info(
        "wrote %s: ratio %.2f:1 with the decoder's weights, %.2f:1 without",
        out, accounting["ratio_with_decoder"], accounting["ratio_without_decoder"],
    )  # fmt: skip
