import pytest
import torch

from cvr.errors import CvrError
from cvr.models import MODELS, build_model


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
