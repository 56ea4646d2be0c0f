"""Train a slice autoencoder on every timestep and variable (``cvr train``).

As the paper: binary cross-entropy between slice and reconstruction, ADADELTA with
rho 0.95, slices sampled at random from all timesteps and variables, until the MSE of a
fixed validation sample of slices stops decreasing (``train.patience`` evaluations
without a new minimum). A step budget and a wall-time budget bound the run. The
validation slices are drawn from the data itself: for a compressor the data to be
compressed is the test set.

``model/checkpoint.pt`` is written every ``checkpoint_every`` steps; a killed run resumes
from it when the config is unchanged. ``model/model.pt`` holds the best weights.
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import math
import os
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch.nn.parallel import DistributedDataParallel

from cvr.device import resolve_device, resolve_precision
from cvr.errors import CvrError
from cvr.formats.raw import open_raw
from cvr.formats.stats import load_stats
from cvr.models import build_model
from cvr.models.fold import for_inference
from cvr.models.io import load_model
from cvr.models.summary import WALL_TIME, cut_sentence, still_falling, wall_time_cut
from cvr.optim import Adadelta
from cvr.outputs import atomic_path, claim_folder, write_csv
from cvr.parallel import use_all_cores
from cvr.plots import plot_training
from cvr.progress import progress
from cvr.quality import psnr
from cvr.slice_pool import Prefetcher, SliceSource, validation_slices
from cvr.slices import slices_per_batch

log = logging.getLogger("cvr")

#: what training writes into its folder (a folder of these alone is training's own)
MODEL_FILES = ("model.pt", "checkpoint.pt", "train_log.csv", "training.png")

EARLY_STOP = "validation MSE stopped decreasing"
LOG_FIELDS = ["step", "elapsed_s", "train_loss", "val_mse", "val_psnr", "slices_per_s"]


def build_from_config(config: dict, n_variables: int):
    """The untrained model that ``model.*`` describes, for data of ``n_variables`` variables."""
    m = config["model"]
    return build_model(m["preset"], channels=n_variables if m["joint"] else 1, latent_channels=m["latent_channels"])


@torch.no_grad()
def evaluate(model, slices: np.ndarray, crop: tuple[int, int], device, batch: int = 32) -> float:
    """MSE of the reconstruction over the unpadded part of the slices, in fp32, ``batch`` slices
    at a time (fewer where the slices are large: :func:`cvr.slices.slices_per_batch`)."""
    model.eval()
    batch = slices_per_batch(batch, slices.shape[-2], slices.shape[-1])
    # the networks rewritten for inference (cvr.models.fold): the same function, as decoding computes it, faster
    encoder, decoder = for_inference(model.encoder), for_inference(model.decoder)
    total, count = 0.0, 0
    y, x = crop
    for i in range(0, len(slices), batch):
        xb = torch.from_numpy(slices[i : i + batch]).to(device).contiguous(memory_format=torch.channels_last)
        rec = decoder(encoder(xb))
        err = (rec[..., :y, :x].float() - xb[..., :y, :x]) ** 2
        total += float(err.sum())
        count += err.numel()
    model.train()
    return total / count


def _fingerprint(config: dict, raw_shape, stats: dict) -> str:
    """What a checkpoint must share with this run to be resumed (budgets may change)."""
    train = {k: v for k, v in config["train"].items() if k not in ("max_steps", "max_minutes", "max_epochs")}
    key = json.dumps(
        [config["model"], train, config["seed"], list(raw_shape), stats["variables"]],
        sort_keys=True,
    )
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def _save_checkpoint(path: Path, state: dict) -> None:
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def _read_checkpoint(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # a damaged checkpoint costs the progress, not the run
        log.warning("%s is unreadable (%s); training afresh", path, type(e).__name__)
        return None


def train(config: dict, raw_path: str | Path, stats_path: str | Path, out_dir: str | Path) -> dict:
    """Train, resuming from ``out_dir/checkpoint.pt`` if present; return a summary."""
    run = _Training(config, raw_path, stats_path, out_dir)
    run.resume()
    run.log_start()
    run.loop()
    return run.finish()


class _Training:
    """One call of :func:`train`: the model, its optimizer and data, what a checkpoint holds, the loop."""

    def __init__(self, config: dict, raw_path, stats_path, out_dir):
        self.config, self.cfg = config, config["train"]
        cfg = self.cfg
        self.out_dir = claim_folder(out_dir, "model", [raw_path, stats_path], MODEL_FILES)
        raw = open_raw(raw_path)
        stats = load_stats(stats_path, raw)
        self.world, self.rank, local_rank = _distributed_env()
        self.device = self._join(resolve_device(cfg["device"]), local_rank)
        use_all_cores(int(os.environ.get("LOCAL_WORLD_SIZE", "1")))
        self.amp_dtype = resolve_precision(cfg["precision"], self.device)
        torch.manual_seed(config["seed"])
        rank = self.rank
        rng = np.random.default_rng([config["seed"], 1] if rank == 0 else [config["seed"], 1, rank])
        self.per_rank_batch = cfg["batch_size"] // self.world
        self.model, self.net = self._model(raw["data"].shape[1])
        self.optimizer = Adadelta(self.model.parameters(), lr=cfg["learning_rate"], rho=cfg["rho"])
        crop_side = cfg["crop"]
        if crop_side is not None and crop_side % self.model.downsample:
            raise CvrError(f"train.crop {crop_side} is not a multiple of {self.model.downsample}, the downsampling "
                           f"of {config['model']['preset']}.")  # fmt: skip
        joint = config["model"]["joint"]
        self.source = SliceSource(raw, stats, self.model.downsample, cfg["cache_mb"], rng, joint, crop=crop_side)
        # validation: windows of the slices as large as training's (whole slices where they are no
        # larger), less their padding
        self.val = validation_slices(raw, stats, self.model.downsample, cfg["validation_slices"], config["seed"], joint,
                                     window=self.source.window)  # fmt: skip
        self.valid = self.source.valid  # training's and validation's: the crops, or whole slices less their padding
        self.cropped = self.valid != (self.source.y, self.source.x)
        self.max_steps, self.step_budget = cfg["max_steps"], "step budget"
        if cfg["max_epochs"] is not None:  # the budget in the data's own terms
            epoch_steps = max(1, math.ceil(cfg["max_epochs"] * self.source.epoch_steps(cfg["batch_size"])))
            if epoch_steps < self.max_steps:
                self.max_steps, self.step_budget = epoch_steps, "epoch budget"
        self.fingerprint = _fingerprint(config, raw["data"].shape, stats)
        self.step, self.elapsed, self.rows = 0, 0.0, []
        self.best = {"val_mse": math.inf, "step": 0, "state_dict": copy.deepcopy(self.model.state_dict())}
        self.stale, self.stop_reason = 0, None
        self.ckpt_path = self.out_dir / "checkpoint.pt"
        self.budget_s = cfg["max_minutes"] * 60.0
        self._reset_loss()

    def _join(self, device: torch.device, local_rank: int) -> torch.device:
        """Under torchrun: one process per GPU (or per CPU share), gradients all-reduced."""
        if self.world == 1:
            return device
        if device.type == "cuda":
            device = torch.device("cuda", local_rank)
            torch.cuda.set_device(device)
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        if self.cfg["batch_size"] % self.world:
            raise CvrError(f"train.batch_size {self.cfg['batch_size']} is not a multiple of the {self.world} "
                           "processes.")  # fmt: skip
        return device

    def _model(self, n_variables: int):
        """The model (from ``train.init_from``'s weights to fine-tune) and what runs it (DDP or itself)."""
        model = build_from_config(self.config, n_variables).to(self.device)
        init_from = self.cfg["init_from"]
        if init_from:
            start, saved = load_model(init_from)
            if saved["model_config"] != model.model_config():
                raise CvrError(f"{init_from}: is a model {saved['model_config']}, "
                               f"but the config asks for {model.model_config()}.")  # fmt: skip
            model.load_state_dict(start.state_dict())
            log.info("starting from the weights of %s", init_from)
        model = model.to(memory_format=torch.channels_last)
        ids = [self.device.index] if self.device.index is not None else None
        return model, (model if self.world == 1 else DistributedDataParallel(model, device_ids=ids))

    def _reset_loss(self) -> None:
        self.loss_sum, self.loss_count = torch.zeros((), device=self.device), 0

    def resume(self) -> None:
        """From ``checkpoint.pt`` where it was made with this config (budgets may differ)."""
        ckpt = _read_checkpoint(self.ckpt_path)
        if ckpt is None:
            return
        if ckpt.get("fingerprint") != self.fingerprint:
            log.info("%s was made with another config; training afresh", self.ckpt_path)
            return
        self.model.load_state_dict(ckpt["model"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.source.restore(ckpt["source"])
        if self.rank == 0:  # other ranks draw on from their own seed: the checkpoint holds rank 0's stream
            self.source.rng.bit_generator.state = ckpt["rng"]
            torch.set_rng_state(ckpt["torch_rng"])
        else:
            self.source.rng = np.random.default_rng([self.config["seed"], 1, self.rank, ckpt["step"]])
        self.step, self.elapsed, self.rows = ckpt["step"], ckpt["elapsed_s"], ckpt["rows"]
        self.best, self.stale = ckpt["best"], ckpt["stale"]
        # a budget that ran out may have been raised since; an early stop stands
        self.stop_reason = ckpt["stop_reason"] if ckpt["stop_reason"] == EARLY_STOP else None
        log.info("resuming training from %s at step %d", self.ckpt_path, self.step)

    def log_start(self) -> None:
        source, cfg = self.source, self.cfg
        log.info(
            "training %s on %s (%s autocast), %s of %d x %d slices of %d volumes, pool %d, batch %d, "
            "at most %d steps (%.2f epochs of the data) or %.1f minutes",
            self.config["model"]["preset"], self.device, str(self.amp_dtype).replace("torch.", ""),
            f"{source.window[0]} x {source.window[1]} crops" if self.cropped else "whole", source.y,
            source.x, source.n_volumes, source.pool_size, cfg["batch_size"], self.max_steps,
            self.max_steps / source.epoch_steps(cfg["batch_size"]), cfg["max_minutes"],
        )  # fmt: skip

    def checkpoint(self) -> None:
        _save_checkpoint(self.ckpt_path, {
            "fingerprint": self.fingerprint, "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(), "rng": self.source.rng.bit_generator.state,
            "source": self.source.state(), "torch_rng": torch.get_rng_state(), "step": self.step,
            "elapsed_s": self.elapsed, "rows": self.rows, "best": self.best, "stale": self.stale,
            "stop_reason": self.stop_reason,
        })  # fmt: skip

    def record(self) -> bool:
        """Evaluate, log a row, keep the best weights; True when the MSE is a new minimum."""
        mse = evaluate(self.model, self.val, self.valid, self.device)
        now = time.perf_counter()
        rate = (self.step - self.mark_step) * self.cfg["batch_size"] / max(now - self.mark, 1e-9)
        self.mark, self.mark_step = now, self.step
        self.rows.append({
            "step": self.step, "elapsed_s": round(self.elapsed, 3),
            "train_loss": float(self.loss_sum) / self.loss_count if self.loss_count else math.nan,
            "val_mse": mse, "val_psnr": psnr(mse), "slices_per_s": round(rate, 2),
        })  # fmt: skip
        self._reset_loss()
        self.bar.set_postfix(val_psnr=f"{psnr(mse):.2f}", refresh=False)
        write_csv(self.out_dir / "train_log.csv", self.rows, LOG_FIELDS)
        if mse < self.best["val_mse"]:
            self.best = {"val_mse": mse, "step": self.step, "state_dict": copy.deepcopy(self.model.state_dict())}
            return True
        return False

    def _over_time(self) -> bool:
        return self.world == 1 and self.elapsed >= self.budget_s  # with several processes, rank 0 decides

    def _train_step(self, prefetch) -> None:
        t0 = time.perf_counter()
        batch = prefetch.batch() if prefetch else torch.from_numpy(self.source.batch(self.per_rank_batch))
        xb = batch.to(self.device, non_blocking=True).contiguous(memory_format=torch.channels_last)
        amp = self.amp_dtype
        with torch.autocast(self.device.type, dtype=amp, enabled=amp != torch.float32):
            rec = self.net(xb)
        # BCE in fp32 outside autocast (it is not autocast-safe on CUDA)
        y, x = self.valid
        loss = F.binary_cross_entropy(rec[..., :y, :x].float(), xb[..., :y, :x])
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.loss_sum += loss.detach()  # no per-step host sync on a GPU
        self.loss_count += 1
        self.step += 1
        self.elapsed += time.perf_counter() - t0
        self.bar.update(1)

    def _evaluate(self) -> None:
        """At an evaluation: "stops decreasing" is no new minimum for ``patience`` evaluations in a row."""
        if self.rank == 0:
            if self.record():
                self.stale = 0
            else:
                self.stale += 1
                if self.stale >= self.cfg["patience"]:
                    self.stop_reason = EARLY_STOP
            if self.world > 1 and self.stop_reason is None and self.elapsed >= self.budget_s:
                self.stop_reason = WALL_TIME
        if self.world > 1:
            self.stop_reason = _shared_stop(self.stop_reason, self.device)

    def loop(self) -> None:
        self.bar = progress(total=self.max_steps, initial=self.step, desc="train", unit="step", disable=self.rank != 0)
        self.mark, self.mark_step = time.perf_counter(), self.step
        self.model.train()
        prefetch = Prefetcher(self.source, self.per_rank_batch) if self.device.type == "cuda" else None
        while self.stop_reason is None:
            if self.step >= self.max_steps:
                self.stop_reason = self.step_budget
                break
            if self._over_time():
                self.stop_reason = WALL_TIME
                break
            self._train_step(prefetch)
            if self.step % self.cfg["eval_every"] == 0 or self.step >= self.max_steps or self._over_time():
                self._evaluate()
            if self.step % self.cfg["checkpoint_every"] == 0 and self.rank == 0:
                self.checkpoint()
        if prefetch:
            prefetch.close()

    def finish(self) -> dict:
        """Rank 0 writes the checkpoint, the log, the plot and the model; the summary."""
        if self.world > 1 and self.rank != 0:
            self.bar.close()
            dist.destroy_process_group()
            return {"rank": self.rank, "steps": self.step, "stop_reason": self.stop_reason}
        if not self.rows:  # resumed at the very end, or a budget of zero steps
            self.record()
        self.bar.close()
        self.checkpoint()
        write_csv(self.out_dir / "train_log.csv", self.rows, LOG_FIELDS)  # the DAG may have removed it after a kill
        summary = self.summary()
        state = {k: v.detach().cpu().contiguous() for k, v in self.best["state_dict"].items()}
        plot_training(self.out_dir / "train_log.csv", self.out_dir / "training.png")
        with atomic_path(self.out_dir / "model.pt") as tmp:
            torch.save({"model_config": self.model.model_config(), "state_dict": state, "summary": summary}, tmp)
        log.info("stopped after %d steps (%s); best validation PSNR %.2f dB at step %d; wrote %s", self.step,
                 self.stop_reason, summary["val_psnr"], self.best["step"], self.out_dir / "model.pt")  # fmt: skip
        if summary["cut_by_wall_time"]:
            log.warning("training: %s", cut_sentence(summary))
        if self.world > 1:
            dist.destroy_process_group()
        return summary

    def summary(self) -> dict:
        cfg, source, best = self.cfg, self.source, self.best
        return {
            "preset": self.config["model"]["preset"], "steps": self.step, "elapsed_s": round(self.elapsed, 2),
            "best_step": best["step"], "val_mse": best["val_mse"], "val_psnr": psnr(best["val_mse"]),
            "stop_reason": self.stop_reason, "device": str(self.device),
            "precision": str(self.amp_dtype).replace("torch.", ""), "batch_size": cfg["batch_size"],
            "crop": list(source.window) if self.cropped else None,
            "epochs": round(self.step / source.epoch_steps(cfg["batch_size"]), 3), "processes": self.world,
            **still_falling(self.rows),
            **wall_time_cut(self.stop_reason, self.step, self.max_steps, self.elapsed, self.rows, cfg["max_minutes"]),
        }  # fmt: skip


STOP_CODES = [None, EARLY_STOP, WALL_TIME]


def _distributed_env() -> tuple[int, int, int]:
    """(world size, rank, local rank) from torchrun's environment; (1, 0, 0) outside it."""
    env = os.environ
    return int(env.get("WORLD_SIZE", "1")), int(env.get("RANK", "0")), int(env.get("LOCAL_RANK", "0"))


def _shared_stop(reason, device) -> str | None:
    """Rank 0's decision to stop, the same on every rank."""
    code = torch.tensor([STOP_CODES.index(reason)], device=device)
    dist.broadcast(code, src=0)
    return STOP_CODES[int(code.item())]
