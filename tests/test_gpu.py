"""The CUDA paths: training, the inference rewrite, decoding of both codecs, on a GPU.

Each test is marked ``gpu`` and skipped, with its reason, where CUDA is not available (CPU
CI); on a GPU machine run them alone with ``pytest -m gpu``.
"""

import numpy as np
import pytest
import torch

from cvr.models import MODELS, build_model

pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA; this machine has no GPU"),
]


@pytest.mark.parametrize("preset", sorted(MODELS))
def test_the_inference_rewrite_on_cuda_computes_what_the_module_computes(preset):
    from cvr.models.fold import for_inference

    torch.manual_seed(0)
    model = build_model(preset).eval().cuda()
    x = torch.rand(4, 1, 40, 56, device="cuda").contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        lat = model.encode(x)
        for half, inp in ((model.encoder, x), (model.decoder, lat)):
            fast = for_inference(half)
            assert torch.allclose(fast(inp).float(), half(inp).float(), atol=1e-4, rtol=1e-3)
            with torch.autocast("cuda", dtype=torch.bfloat16):
                want, got = half(inp).float(), fast(inp).float()
            assert (got - want).abs().max() <= 0.05 * want.abs().max()


def test_training_on_cuda_and_decoding_there_agrees_with_the_cpu(tmp_path):
    from cvr import synth
    from cvr.encode import encode
    from cvr.formats.latent import LatentStore
    from cvr.ingest import ingest
    from cvr.normalise import normalise
    from cvr.train import train
    from tests.conftest import tiny_config

    cfg = tiny_config(tmp_path, train={"device": "cuda", "precision": "auto", "max_steps": 8, "eval_every": 4})
    d = tmp_path / "tiny"
    synth.write(cfg, d / "input")
    ingest(cfg, d / "raw.zarr")
    normalise(cfg, d / "raw.zarr", d / "stats.json")
    summary = train(cfg, d / "raw.zarr", d / "stats.json", d / "model")
    assert summary["device"].startswith("cuda") and summary["steps"] == 8
    encode(cfg, d / "raw.zarr", d / "stats.json", d / "model" / "model.pt", d / "latent.zarr")
    on_gpu = LatentStore(d / "latent.zarr", device="cuda").decode_timestep(1)
    on_cpu = LatentStore(d / "latent.zarr", device="cpu").decode_timestep(1)
    span = on_cpu.max() - on_cpu.min()
    assert np.abs(on_gpu - on_cpu).max() <= 1e-3 * span


def test_the_corrected_sz3_store_decodes_on_cuda_as_on_the_cpu(pipeline, tmp_path):
    from cvr.config import load
    from cvr.encode import encode
    from cvr.formats.latent import LatentStore

    d = pipeline["dir"]
    cfg = load({**pipeline["config"], "encode": {"codec": "corrected-sz3", "target_ratio": 8,
                                                 "correction": {"steps": 40, "min_gain_db": -100}}})  # fmt: skip
    encode(cfg, d / "raw.zarr", d / "stats.json", d / "model" / "model.pt", tmp_path / "latent.zarr")
    on_cpu = LatentStore(tmp_path / "latent.zarr", device="cpu", precision="fp32")
    on_gpu = LatentStore(tmp_path / "latent.zarr", device="cuda", precision="fp32")
    assert on_gpu.joint  # the correction was kept: the GPU runs the network (and decodes SZ3 ahead)
    for t in range(on_cpu.shape[0]):  # in order, so the next timestep's SZ3 is decoded ahead
        a, b = on_cpu.decode_timestep(t), on_gpu.decode_timestep(t)
        bounds = on_cpu.sz3_bounds(t).max(axis=1)
        assert (np.abs(a - b).max(axis=(1, 2, 3)) <= 0.01 * bounds + 1e-6).all()
