"""Migration as users do it: a model written the reference's way, interop reading what it writes,
checkpoints with any elementwise activation torch offers, and malformed arguments named."""

from __future__ import annotations

import pytest
import torch
from torch import nn

import fusionlib as fl
from fusionlib import interop
from fusionlib.layers import ACTIVATIONS

from .reference_fusions import reference_forward, reference_state

SIZES = {"input_dims": [7, 5], "output_dim": 3}


class ReferenceStyleModel(nn.Module):
    """A block.bootstrap model as its VRD network is written: the fusion gets one list of inputs."""

    def __init__(self, fusion: nn.Module) -> None:
        super().__init__()
        self.subject = nn.Linear(4, 7, dtype=torch.float64)
        self.object = nn.Linear(4, 5, dtype=torch.float64)
        self.fusion = fusion

    def forward(self, subject: torch.Tensor, obj: torch.Tensor) -> torch.Tensor:
        return self.fusion([self.subject(subject), self.object(obj)])


@pytest.mark.parametrize(
    "options",
    [
        {"type": "block", **SIZES, "mm_dim": 20, "chunks": 5, "rank": 3},
        {"type": "mlb", **SIZES, "mm_dim": 10},
        {"type": "cat_mlp", **SIZES, "dimensions": [8]},
    ],
    ids=["block", "mlb", "cat_mlp"],
)
def test_the_migration_recipe_works_on_a_model_that_passes_a_list(options):
    state = reference_state("block", options)
    model = ReferenceStyleModel(interop.from_reference(options, state, dtype=torch.float64)).eval()
    subject, obj = torch.randn(6, 4, dtype=torch.float64), torch.randn(6, 4, dtype=torch.float64)
    with torch.no_grad():
        expected = reference_forward("block", options, state, model.subject(subject), model.object(obj))
        torch.testing.assert_close(model(subject, obj), expected, rtol=1e-9, atol=1e-11)


def test_cat_mlp_without_hidden_layers_or_activation_round_trips():
    fusion = fl.create("cat_mlp", [12, 20], 5, dimensions=[], activ_hidden=None, dtype=torch.float64).eval()
    options, state = interop.to_reference(fusion)
    assert options["activation"] is None
    back = interop.from_reference(options, state, dtype=torch.float64).eval()
    x0, x1 = torch.randn(4, 12, dtype=torch.float64), torch.randn(4, 20, dtype=torch.float64)
    with torch.no_grad():
        torch.testing.assert_close(back(x0, x1), fusion(x0, x1), rtol=0, atol=0)
        torch.testing.assert_close(reference_forward("block", options, state, x0, x1), fusion(x0, x1))


@pytest.mark.parametrize("name", sorted(ACTIVATIONS))
def test_every_elementwise_activation_of_torch_loads_and_matches_the_reference(name):
    # The references call getattr(torch.nn.functional, name)(x): reference_forward does the same.
    options = {"type": "mlb", **SIZES, "mm_dim": 10, "activ_input": name, "activ_output": name}
    state = reference_state("block", options)
    fusion = interop.from_reference(options, state, dtype=torch.float64).eval()
    x0, x1 = torch.randn(5, 7, dtype=torch.float64), torch.randn(5, 5, dtype=torch.float64)
    with torch.no_grad():
        expected = reference_forward("block", options, state, x0, x1)
        torch.testing.assert_close(fusion(x0, x1), expected, rtol=1e-9, atol=1e-11)
    options_back, _ = interop.to_reference(fusion)
    assert options_back["activ_input"] == name


def test_every_activation_table_entry_is_torch_functional_by_that_name():
    x = torch.linspace(-3, 3, 25, dtype=torch.float64)
    for name, function in ACTIVATIONS.items():
        torch.testing.assert_close(function(x), getattr(torch.nn.functional, name)(x), rtol=0, atol=0)


def test_a_state_dict_that_is_not_a_mapping_is_an_interop_error():
    options = {"type": "mlb", **SIZES, "mm_dim": 10}
    with pytest.raises(interop.InteropError, match=r"state_dict must be a mapping .* got list"):
        interop.from_reference(options, [1, 2])
