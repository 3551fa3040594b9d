r"""MCB: compact bilinear pooling by count sketches and the FFT (Fukui et al., 2016).

Axis legend: ``*`` broadcast leading dims, ``m`` sketch length (``mm_dim``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from .. import functional as F
from .._base import Fusion
from .._layers import activation, apply_layer, dropout
from .._registry import register
from ..analytics import linear_flops, linear_parameters
from ._common import check_projected_hyperparameters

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

    Args:
        input_dims: last dimension of each input (two or more).
        output_dim: last dimension of the output.
        mm_dim: sketch length (default 16000, as block.bootstrap.pytorch).
        activ_output: activation on the output (default ``None``; the reference applies ReLU).
        normalize: signed square root then L2 normalisation of the pooled vector, as in the paper
            (default False, as the reference).
        dropout_output: dropout on the output.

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

    mm_dim: int
    activ_output: str | None
    normalize: bool
    dropout_output: float

    def __init__(
        self,
        input_dims: Sequence[int],
        output_dim: int,
        *,
        mm_dim: int = 16000,
        activ_output: str | None = None,
        normalize: bool = False,
        dropout_output: float = 0.0,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> None:
        super().__init__(
            input_dims, output_dim, device=device, dtype=dtype, mm_dim=mm_dim, activ_output=activ_output, normalize=normalize,
            dropout_output=dropout_output,
        )  # fmt: skip
        for index, dim in enumerate(self.input_dims):
            hashes = torch.empty(dim, dtype=torch.long, device=device)
            self.register_buffer(f"sketch_hashes_{index}", hashes)
            self.register_buffer(f"sketch_signs_{index}", torch.empty(dim, device=device, dtype=dtype))
        self.linear_out = nn.Linear(self.mm_dim, self.output_dim, device=device, dtype=dtype)
        self.output_activation = activation(self.activ_output)
        self.output_dropout = dropout(self.dropout_output)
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

    @classmethod
    def check_hyperparameters(
        cls, input_dims: tuple[int, ...], output_dim: int, hyperparameters: dict[str, Any]
    ) -> dict[str, Any]:
        return check_projected_hyperparameters(cls.__name__, input_dims, hyperparameters)

    def check_inputs(self, inputs: Sequence[Any]) -> None:
        """The shape checks of every fusion, and the dtypes: MCB has no matrix multiply on its inputs that
        would refuse a mismatch, so a float64 input would silently run in float32 and an integer one
        truncate. Under autocast the output layer casts, as ``nn.Linear`` does."""
        super().check_inputs(inputs)
        expected = self.linear_out.weight.dtype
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

    def fusion_forward(self, *inputs: Tensor) -> Tensor:
        sketched = [
            F.count_sketch(x, hashes, signs, self.mm_dim) for x, (hashes, signs) in zip(inputs, self.sketches)
        ]
        pooled = F.circular_convolution(sketched)
        if self.normalize:
            pooled = F.power_normalize(pooled)
        out = self.linear_out(pooled.to(self.linear_out.weight.dtype))
        return apply_layer(self.output_dropout, apply_layer(self.output_activation, out))

    @classmethod
    def num_parameters(cls, input_dims: Sequence[int], output_dim: int, **hyperparameters: Any) -> int:
        _, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        return linear_parameters(hp["mm_dim"], out)

    @classmethod
    def flops(cls, input_dims: Sequence[int], output_dim: int, batch: int = 1, **hyperparameters: Any) -> int:
        dims, out, hp = cls.resolve_hyperparameters(input_dims, output_dim, **hyperparameters)
        mm_dim = hp["mm_dim"]
        # The usual estimate of a real FFT of length m, 2.5 m log2 m, for n forward and one inverse.
        ffts = round((len(dims) + 1) * 2.5 * mm_dim * math.log2(mm_dim)) * batch if mm_dim > 1 else 0
        return ffts + linear_flops(mm_dim, out, batch)
