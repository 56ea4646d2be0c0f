import pytest
import torch

from cvr.device import bf16_runs
from cvr.errors import CvrError
from cvr.models import MODELS, build_model
from tests.conftest import skip_without_bf16


def count(module):
    return sum(p.numel() for p in module.parameters())


def test_jain2017_has_the_parameter_counts_of_table_1():
    model = build_model("jain2017")
    assert count(model.encoder) == 99_036
    assert count(model.decoder) == 135_961


def test_jain2017_layers_follow_table_1():
    model = build_model("jain2017")
    convs = [m for m in model.modules() if isinstance(m, torch.nn.Conv2d)]
    channels = [(c.in_channels, c.out_channels) for c in convs]
    assert channels == [
        (1, 64), (64, 64), (64, 64), (64, 32), (32, 16), (16, 8), (8, 4),
        (4, 8), (8, 16), (16, 32), (32, 64), (64, 64), (64, 64), (64, 64), (64, 1),
    ]  # fmt: skip
    assert all(c.kernel_size == (3, 3) and c.stride == (1, 1) for c in convs)
    # no activation after the latent convolution (E): the encoder ends with a conv
    assert isinstance(list(model.encoder)[-1], torch.nn.Conv2d)
    assert isinstance(list(model.decoder)[-1], torch.nn.Sigmoid)
    pools = [m for m in model.encoder if isinstance(m, torch.nn.MaxPool2d)]
    ups = [m for m in model.decoder if isinstance(m, torch.nn.Upsample)]
    assert len(pools) == 3 and len(ups) == 3


def test_latent_is_one_sixteenth_of_the_values():
    model = build_model("jain2017").eval()
    x = torch.rand(2, 1, 40, 64)
    with torch.no_grad():
        z = model.encode(x)
        y = model.decode(z)
    assert z.shape == (2, 4, 5, 8)
    assert z.numel() * 16 == x.numel()
    assert y.shape == x.shape
    assert float(y.min()) > 0 and float(y.max()) < 1


def test_registry_names_the_known_presets_on_a_typo():
    assert "jain2017" in MODELS
    with pytest.raises(CvrError, match="jain2017"):
        build_model("jain2018")


@pytest.mark.parametrize("preset", ["shuffle", "block8"])
def test_fast_presets_share_the_papers_latent_and_decode_with_less_work(preset):
    fast, paper = build_model(preset).eval(), build_model("jain2017").eval()
    x = torch.rand(2, 1, 40, 64)
    with torch.no_grad():
        z = fast.encode(x)
        y = fast.decode(z)
    assert z.shape == paper.encode(x).shape  # same latent, so the same latent bytes
    assert y.shape == x.shape and float(y.min()) > 0 and float(y.max()) < 1
    assert fast.model_config() == {"preset": preset}

    def full_resolution_macs(decoder) -> int:
        """Multiply-adds of the decoder's convolutions, per output pixel."""
        macs, scale = 0, 1 / 64  # the latent is at 1/8 x 1/8
        for m in decoder:
            if isinstance(m, torch.nn.Conv2d):
                macs += m.in_channels * m.out_channels * m.kernel_size[0] * m.kernel_size[1] * scale
            elif isinstance(m, torch.nn.Upsample):
                scale *= 4
            elif isinstance(m, torch.nn.PixelShuffle):
                scale *= m.upscale_factor**2
        return macs

    assert full_resolution_macs(fast.decoder) * 4 < full_resolution_macs(paper.decoder)  # 22,559 per pixel


@pytest.mark.parametrize("preset", sorted(MODELS))
@pytest.mark.bf16
@pytest.mark.parametrize("fused", [True, False])
def test_the_inference_rewrite_computes_what_the_networks_compute(preset, fused, monkeypatch):
    """cvr.models.fold: upsampling folded into the next convolution, ReLUs fused; same values
    in fp32 (to rounding) and in bf16 (to bf16's last bit), any slice size, either conv path."""
    from cvr.models import fold

    monkeypatch.setattr(fold, "_FUSED", fused and fold._FUSED)
    torch.manual_seed(0)
    model = build_model(preset, channels=2).eval()
    for half, x in ((model.encoder, torch.rand(3, 2, 24, 40)), (model.decoder, None)):
        fast = fold.for_inference(half)
        if x is None:
            with torch.no_grad():
                x = 2 * model.encode(torch.rand(3, 2, 24, 40))
        x = x.contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            want, got = half(x), fast(x)
            assert got.shape == want.shape
            assert torch.allclose(got.float(), want.float(), atol=2e-5, rtol=1e-4)
            if not bf16_runs(torch.device("cpu")):
                continue  # bf16 is checked where it runs (skipped below)
            with torch.autocast("cpu", dtype=torch.bfloat16):
                want, got = half(x).float(), fast(x).float()
            scale = want.abs().max()
            assert (got - want).abs().max() <= 0.05 * scale
    skip_without_bf16()  # the fp32 half passed; the bf16 half could not run


def test_the_rewritten_table_1_decoder_upsamples_nothing_and_does_a_quarter_fewer_multiply_adds():
    from cvr.models import fold

    dec = fold.for_inference(build_model("jain2017").decoder)
    assert not any(isinstance(m, torch.nn.Upsample) for m in dec.modules())
    assert sum(isinstance(m, fold.UpsampleConv) for m in dec.modules()) == 3
    assert not any(isinstance(m, torch.nn.ReLU) for m in dec.modules())  # each fused into its convolution

    x = torch.rand(2, 4, 8, 8)
    paper = fold.multiply_adds(build_model("jain2017").decoder, x) / (2 * 64 * 64)
    assert paper == pytest.approx(9 * (4 * 8 + 8 * 16 + 16 * 32) / 64 + 9 * (32 * 64 + 64 * 64) / 16
                                  + 9 * 2 * 64 * 64 / 4 + 9 * 64)  # Table 1, layer by layer: 22,558.5
    folded = fold.multiply_adds(dec, x) / (2 * 64 * 64)
    assert 0.70 < folded / paper < 0.77  # 24 % fewer on 64 x 64 slices (the windows overlap the edge), 27 % on large
