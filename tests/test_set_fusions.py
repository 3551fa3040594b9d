"""The set fusions, AttentionSum and Deepset, against their formulas in float64 (einsum and loops written
here), TorchMultimodal's counts, their exact absence and the deepset's input axis."""

from __future__ import annotations

import itertools

import pytest
import torch

import fusionlib as fl

DIMS = {"image": 128, "text": 256, "audio": 64}
SMALL = {"image": 6, "text": 9, "audio": 4}


def inputs_for(dims, leading=(5,), seed=0):
    generator = torch.Generator().manual_seed(seed)
    return {
        name: torch.randn(*leading, d, dtype=torch.float64, generator=generator) for name, d in dims.items()
    }


def build(name, dims=SMALL, output_dim=5, **options):
    torch.manual_seed(0)
    return fl.create(name, input_dims=dims, output_dim=output_dim, **options).double().eval()


# ------------------------------------------------------------------------------------------ AttentionSum
def attention_sum_reference(fusion, inputs, present=None):
    """``sum_i w_i (W_i x_i + b_i)``, ``w = softmax(W_a [x_1; ...; x_n] + b_a)`` over the present inputs."""
    xs = [inputs[name] for name in fusion.input_names]
    if present is not None:
        xs = [torch.where(present[:, i : i + 1], x, 0) for i, x in enumerate(xs)]
    logits = torch.einsum("bk,nk->bn", torch.cat(xs, -1), fusion.attention.weight) + fusion.attention.bias
    if present is not None:
        logits = logits.masked_fill(~present, float("-inf"))
    weights = torch.softmax(logits, dim=-1).nan_to_num(0.0)
    projected = [torch.einsum("bd,od->bo", x, p.weight) + p.bias for x, p in zip(xs, fusion.encodings)]
    return sum(weights[:, i : i + 1] * h for i, h in enumerate(projected))


def test_attention_sum_has_torchmultimodals_count():
    # AttentionFusionModule({image: 128, text: 256, audio: 64}, encoding_projection_dim=64): the attention's
    # Linear(448, 3) and one Linear(d, 64) per modality.
    expected = (448 * 3 + 3) + sum(d * 64 + 64 for d in DIMS.values())
    assert expected == 30211
    fusion = fl.create("attention_sum", input_dims=DIMS, output_dim=64)
    assert fl.count_parameters(fusion) == fl.AttentionSum.num_parameters(DIMS, 64) == expected


def test_attention_sum_is_its_formula():
    fusion = build("attention_sum")
    inputs = inputs_for(SMALL)
    torch.testing.assert_close(
        fusion(inputs), attention_sum_reference(fusion, inputs), rtol=1e-12, atol=1e-12
    )
    weights = fusion.weights(inputs)
    torch.testing.assert_close(weights.sum(-1), torch.ones(5, dtype=torch.float64), rtol=1e-12, atol=1e-12)


def test_attention_sum_of_equal_projections_is_that_projection():
    fusion = build("attention_sum", dims={"a": 4, "b": 4, "c": 4})
    with torch.no_grad():
        for encoding in fusion.encodings[1:]:
            encoding.load_state_dict(fusion.encodings[0].state_dict())
    x = torch.randn(3, 4, dtype=torch.float64)
    # The weights differ per input (the attention sees a different slice for each), the projections do not.
    out = fusion(a=x, b=x, c=x)
    torch.testing.assert_close(out, fusion.encodings[0](x), rtol=1e-12, atol=1e-12)


def test_attention_sum_with_one_input_present_is_its_projection_and_absence_is_exact():
    fusion = build("attention_sum", missing_inputs=True)
    inputs = inputs_for(SMALL)
    torch.testing.assert_close(
        fusion(text=inputs["text"]), fusion.encodings[1](inputs["text"]), rtol=1e-12, atol=1e-12
    )
    present = torch.tensor([[1, 1, 1], [1, 0, 1], [0, 1, 0], [0, 0, 1], [0, 0, 0]], dtype=torch.bool)
    poisoned = {
        name: torch.where(present[:, i : i + 1], x, float("nan"))
        for i, (name, x) in enumerate(inputs.items())
    }
    out = fusion(poisoned, present=present)
    torch.testing.assert_close(out, attention_sum_reference(fusion, inputs, present), rtol=1e-12, atol=1e-12)
    assert torch.equal(out[4], torch.zeros(5, dtype=torch.float64))
    weights = fusion.weights(poisoned, present=present)
    assert torch.equal(weights == 0, ~present)


# ------------------------------------------------------------------------------------------------ Deepset
def deepset_reference(fusion, inputs, present=None):
    """A loop over samples and over the present inputs, as a deepset of the present inputs alone."""
    names = fusion.input_names
    rows = next(iter(inputs.values())).shape[0]
    outputs = []
    for row in range(rows):
        members = [i for i in range(len(names)) if present is None or present[row, i]]
        hidden = []
        for i in members:
            x = inputs[names[i]][row]
            if fusion.project:
                linear = fusion.projections.linears[i]
                x = linear.weight @ x + linear.bias
            hidden.append(x)
        if not hidden:
            outputs.append(fusion.linear_out.bias.clone())
            continue
        h = torch.stack(hidden)  # (members, p)
        raw = h
        if fusion.norm == "features":
            h = h / h.norm(p=fusion.norm_p, dim=1, keepdim=True).clamp_min(1e-12)
        elif fusion.norm == "inputs":
            h = h / h.norm(p=fusion.norm_p, dim=0, keepdim=True).clamp_min(1e-12)
        if fusion.attention:  # weights from the projections, applied to their normalised values
            scores = torch.stack(
                [fusion.attention_score.weight @ torch.tanh(fusion.attention_hidden.weight @ v + fusion.attention_hidden.bias)
                 + fusion.attention_score.bias for v in raw]
            )  # fmt: skip
            h = h * torch.softmax(scores, dim=0)
        pooled = {"sum": h.sum(0), "mean": h.mean(0), "max": h.max(0).values}[fusion.pooling]
        outputs.append(fusion.linear_out.weight @ pooled + fusion.linear_out.bias)
    return torch.stack(outputs)


def test_deepset_has_torchmultimodals_count():
    # DeepsetFusionModule(dims, mlp=Linear(64, 10), torch.sum, apply_attention=True, use_auto_mapping=True):
    # Linear(d, 64) per modality, attention Linear(64, 32) -> Tanh -> Linear(32, 1), the MLP.
    expected = sum(d * 64 + 64 for d in DIMS.values()) + (64 * 32 + 32) + (32 + 1) + (64 * 10 + 10)
    assert expected == 31627
    fusion = fl.create("deepset", input_dims=DIMS, output_dim=10, attention=True)
    assert fl.count_parameters(fusion) == fl.Deepset.num_parameters(DIMS, 10, attention=True) == expected
    assert fusion.set_width() == 64


@pytest.mark.parametrize(
    ("pooling", "norm", "attention"),
    itertools.product(("sum", "mean", "max"), ("features", "inputs", "none"), (False, True)),
)
def test_deepset_is_its_formula_and_exactly_the_deepset_of_its_present_inputs(pooling, norm, attention):
    fusion = build("deepset", pooling=pooling, norm=norm, attention=attention, missing_inputs=True)
    inputs = inputs_for(SMALL, (6,))
    torch.testing.assert_close(fusion(inputs), deepset_reference(fusion, inputs), rtol=1e-10, atol=1e-12)
    present = torch.tensor(
        [[1, 1, 1], [1, 0, 1], [0, 1, 0], [0, 0, 1], [1, 1, 0], [0, 0, 0]], dtype=torch.bool
    )
    poisoned = {
        name: torch.where(present[:, i : i + 1], x, float("nan"))
        for i, (name, x) in enumerate(inputs.items())
    }
    out = fusion(poisoned, present=present)
    torch.testing.assert_close(out, deepset_reference(fusion, inputs, present), rtol=1e-10, atol=1e-12)


def test_deepset_pools_over_the_inputs_never_over_the_tokens():
    fusion = build("deepset", attention=True, norm="inputs")
    tokens = inputs_for(SMALL, (2, 7))  # (B, T, d): 7 tokens per sample
    out = fusion(tokens)
    assert out.shape == (2, 7, 5)
    for b, t in itertools.product(range(2), range(7)):
        one = {name: x[b, t][None] for name, x in tokens.items()}
        torch.testing.assert_close(out[b, t], deepset_reference(fusion, one)[0], rtol=1e-10, atol=1e-12)


def test_deepset_is_invariant_to_the_order_of_a_set_of_unprojected_inputs():
    fusion = build("deepset", dims={"a": 5, "b": 5, "c": 5}, project=False, attention=True, pooling="max")
    inputs = inputs_for({"a": 5, "b": 5, "c": 5})
    expected = fusion(inputs)
    values = list(inputs.values())
    for order in itertools.permutations(range(3)):
        permuted = dict(zip("abc", (values[i] for i in order)))
        torch.testing.assert_close(fusion(permuted), expected, rtol=1e-12, atol=1e-12)


def test_deepset_refuses_unequal_widths_without_projections():
    with pytest.raises(
        ValueError, match=r"project=False uses the inputs as the set, so input_dims must be equal"
    ):
        fl.create("deepset", input_dims=(4, 5), output_dim=3, project=False)
    with pytest.raises(ValueError, match=r"norm_p must be a positive number, got 0"):
        fl.create("deepset", input_dims=(4, 5), output_dim=3, norm_p=0)


@pytest.mark.parametrize("name", ["attention_sum", "deepset"])
def test_the_plain_formulation_is_torchmultimodals_code_on_the_same_weights(name):
    fusion = build(name, **({"attention": True} if name == "deepset" else {}))
    inputs = list(inputs_for(SMALL).values())
    torch.testing.assert_close(fusion.plain_formulation()(*inputs), fusion(*inputs), rtol=1e-12, atol=1e-12)


def test_the_deepset_scores_bias_is_gradient_free_as_declared():
    # Added to every input's score, the softmax over the inputs cancels it: its gradient is rounding.
    fusion = build("deepset", attention=True).train()
    inputs = inputs_for(SMALL, (8,))
    (fusion(inputs) * torch.randn(8, 5, dtype=torch.float64)).sum().backward()
    assert fusion.zero_gradient_parameters == ("attention_score.bias",)
    assert float(fusion.attention_score.bias.grad.abs().max()) < 1e-12
    assert float(fusion.attention_score.weight.grad.abs().max()) > 1e-6  # the weight is not


def test_the_deepsets_attention_is_not_divided_out_by_the_feature_normalisation():
    # TorchMultimodal weights, then normalises along the features: normalize(w h) == normalize(h) for w > 0,
    # so its attention cancels. fusionlib normalises, then weights: the attention changes the output.
    fusion = build("deepset", attention=True, norm="features")
    inputs = inputs_for(SMALL, (6,))
    stacked = torch.stack([p(inputs[n]) for n, p in zip(fusion.input_names, fusion.projections.linears)], 1)
    weights = torch.softmax(fusion.attention_score(torch.tanh(fusion.attention_hidden(stacked))), dim=1)
    normalize = torch.nn.functional.normalize
    torch.testing.assert_close(
        normalize(stacked * weights, dim=2), normalize(stacked, dim=2)
    )  # the cancellation
    without = build("deepset", attention=False, norm="features")
    without.load_state_dict(fusion.state_dict(), strict=False)
    assert (fusion(inputs) - without(inputs)).abs().max() > 1e-3
