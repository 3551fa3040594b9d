r"""MCB: compact bilinear pooling by count sketches and the FFT (Fukui et al., 2016).

Axis legend: ``*`` broadcast leading dims, ``m`` sketch length (``mm_dim``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from .. import options
from .._base import Fusion
from .._registry import register
from ..analytics import linear_flops, linear_parameters
from ..functional import circular_convolution, count_sketch, power_normalize
from ..plain import apply_activation, copy_linear, reference_power_normalize

__all__ = ["MCB"]


@register("mcb")
class MCB(Fusion):
    r"""MCB fusion: the circular convolution of the inputs' count sketches approximates their outer product.

    $$z = \mathrm{FFT}^{-1}\Big(\prod_{i=1}^{n} \mathrm{FFT}\big(\psi_i(x_i)\big)\Big),\qquad
    y = \sigma_o\big(W_o\,\mathrm{norm}(z) + b_o\big)$$

    $\psi_i$ is a count sketch with fixed random hashes $h_i \in [0, m)^{d_i}$ and signs
    $s_i \in \{\pm 1\}^{d_i}$, kept as buffers (saved in the state dict, redrawn by
    ``reset_parameters``); $\langle \psi(x \otimes y), \psi(x' \otimes y') \rangle$ estimates
    $\langle x \otimes y, x' \otimes y' \rangle$ without forming the outer product. With more inputs
    the sketches of all of them are convolved. The FFTs run in float32 for half-precision inputs.
    From "Multimodal Compact Bilinear Pooling for Visual Question Answering and Visual Grounding"
    (EMNLP 2016).

    Shape:
        inputs ``(*, input_dims[i])`` with broadcastable leading dims; output ``(*, output_dim)``.

    Attributes:
        sketch_hashes_{i}: ``(input_dims[i],)`` int64 buffer. sketch_signs_{i}: ``(input_dims[i],)`` of +-1.
        linear_out: ``nn.Linear(mm_dim, output_dim)``, the only trainable layer.

    Examples:
        >>> import torch, fusionlib as fl
        >>> fl.MCB((26, 256), 7, mm_dim=512)(torch.randn(3, 26), torch.randn(3, 256)).shape
        torch.Size([3, 7])
    """

    mm_dim: int = options.size(default=16000, doc="sketch length", role="merged_width", examples=range(2, 65))
    activ_output: str | None = options.activation(
        default=None, doc="activation on the output", role="output_activation"
    )
    normalize: bool = options.flag(
        default=False,
        doc="signed square root, then L2 normalisation, of the pooled vector",
        role="normalization",
    )
    dropout_output: float = options.probability(
        default=0.0, doc="dropout on the output", role="output_dropout"
    )

    small_config = {"input_dims": (6, 9), "output_dim": 5, "mm_dim": 32, "normalize": True}
    benchmark_settings = {"beef": {"mm_dim": 1024}, "vqa": {"mm_dim": 16000}}

    linear_out: nn.Linear = options.built()

    def projection_width(self) -> None:
        return None  # the count sketches take the inputs as they are

    def build(self, *, device: torch.device | str | None, dtype: torch.dtype | None) -> None:
        for index, dim in enumerate(self.input_dims):
            hashes = torch.empty(dim, dtype=torch.long, device=device)
            self.register_buffer(f"sketch_hashes_{index}", hashes)
            self.register_buffer(f"sketch_signs_{index}", torch.empty(dim, device=device, dtype=dtype))
        self._reset_sketches()

    @property
    def sketches(self) -> list[tuple[Tensor, Tensor]]:
        """The ``(hashes, signs)`` buffers of each input."""
        return [
            (getattr(self, f"sketch_hashes_{i}"), getattr(self, f"sketch_signs_{i}"))
            for i in range(len(self.input_dims))
        ]

    def _reset_sketches(self) -> None:
        for hashes, signs in self.sketches:
            hashes.random_(0, self.mm_dim)
            signs.random_(0, 2).mul_(2).sub_(1)

    def reset_parameters(self) -> None:
        self.linear_out.reset_parameters()
        self._reset_sketches()

    def check_inputs(self, inputs: Sequence[Any]) -> None:
        """The shape checks of every fusion, and the dtypes: MCB has no matrix multiply on its inputs that
        would refuse a mismatch, so a float64 input would silently run in float32 and an integer one
        truncate. Under autocast the output layer casts, as ``nn.Linear`` does."""
        super().check_inputs(inputs)
        expected = self._modules["linear_out"]._parameters["weight"].dtype  # type: ignore[union-attr]
        for index, x in enumerate(inputs):
            if x.dtype == expected:
                continue
            if not x.is_floating_point():
                raise TypeError(
                    f"MCB: input {index} must be a floating-point tensor of the fusion's dtype {expected}, "
                    f"got {x.dtype}"
                )
            if not torch.is_autocast_enabled(x.device.type):
                raise TypeError(
                    f"MCB: input {index} has dtype {x.dtype} but the fusion's parameters are {expected}; "
                    f"convert the input, or the fusion with .to({x.dtype})"
                )

    def merge(self, projected: list[Tensor]) -> Tensor:
        # The buffers from _buffers: the `sketches` property's attribute reads cost 8 us at batch 1.
        buffers = self._buffers
        sketched = [
            count_sketch(x, buffers[f"sketch_hashes_{i}"], buffers[f"sketch_signs_{i}"], self.mm_dim)  # type: ignore[arg-type]
            for i, x in enumerate(projected)
        ]
        return circular_convolution(sketched)

    def normalization(self, fused: Tensor) -> Tensor:
        # Under autocast the FFT ran in float32; the output layer takes the parameters' dtype.
        if self.normalize:
            fused = power_normalize(fused)
        dtype = self._modules["linear_out"]._parameters["weight"].dtype  # type: ignore[union-attr]
        return fused if fused.dtype == dtype else fused.to(dtype)

    def plain_formulation(self) -> nn.Module:
        return PlainMCB(self)

    @classmethod
    def closed_form_parameters(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any]) -> int:
        return linear_parameters(hp["mm_dim"], out)

    @classmethod
    def closed_form_flops(cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int) -> int:
        return cls.closed_form_uncounted_flops(dims, out, hp, batch) + linear_flops(hp["mm_dim"], out, batch)

    @classmethod
    def closed_form_uncounted_flops(
        cls, dims: tuple[int, ...], out: int, hp: dict[str, Any], batch: int
    ) -> int:
        mm_dim = hp["mm_dim"]
        # The usual estimate of a real FFT of length m, 2.5 m log2 m, for n forward and one inverse.
        return round((len(dims) + 1) * 2.5 * mm_dim * math.log2(mm_dim)) * batch if mm_dim > 1 else 0


class PlainMCB(nn.Module):
    """MCB with dense count-sketch matrices (as compact bilinear pooling packages do) and real FFTs."""

    def __init__(self, fusion: MCB) -> None:
        super().__init__()
        self.normalize, self.activ_output = fusion.normalize, fusion.activ_output
        self.linear_out = copy_linear(fusion.linear_out.weight, fusion.linear_out.bias)
        weight = fusion.linear_out.weight
        for index, (hashes, signs) in enumerate(fusion.sketches):
            matrix = torch.zeros(len(hashes), fusion.mm_dim, device=weight.device, dtype=weight.dtype)
            matrix[torch.arange(len(hashes)), hashes] = signs.to(weight.dtype)
            self.register_buffer(f"sketch_{index}", matrix)

    def forward(self, *inputs: Tensor) -> Tensor:
        # FFTs in float32 at least (CPU FFTs have no half-precision kernels).
        dtype = torch.promote_types(inputs[0].dtype, torch.float32)
        spectra = [
            torch.fft.rfft(x.to(dtype) @ getattr(self, f"sketch_{i}").to(dtype)) for i, x in enumerate(inputs)
        ]
        product = spectra[0]
        for spectrum in spectra[1:]:
            product = product * spectrum
        z = torch.fft.irfft(product, n=self.linear_out.in_features).to(inputs[0].dtype)
        if self.normalize:
            z = reference_power_normalize(z)
        return apply_activation(self.activ_output, self.linear_out(z))
