"""One thread against two: the same formula, split over cores another way, within the rounding bound of
the fusion's dtype and sizes (`fusionlib.testing.tolerances`), forward and backward."""

from __future__ import annotations

import pytest
import torch

import fusionlib as fl
from fusionlib.testing.tolerances import fusion_tolerance

from .configs import SMALL


@pytest.fixture
def restore_threads():
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize("name", fl.list_fusions())
def test_one_thread_and_two_compute_the_same_function(name, restore_threads):
    torch.manual_seed(0)
    fusion = fl.create(name, **SMALL[name]).eval()
    generator = torch.Generator().manual_seed(1)
    inputs = [torch.randn(256, d, generator=generator) for d in fusion.input_dims]

    def run(threads):
        torch.set_num_threads(threads)
        fusion.zero_grad()
        out = fusion(*inputs)
        out.square().sum().backward()
        grads = torch.cat([p.grad.flatten() for p in fusion.parameters()])
        return out.detach(), grads

    (one, one_grads), (two, two_grads) = run(1), run(2)
    tolerance = fusion_tolerance(fusion, torch.float32)
    tolerance.assert_close(two, one, f"{name} on two threads")
    tolerance.assert_close(two_grads, one_grads, f"{name}'s gradients on two threads")
