"""The VQA example: its data is the task it claims, its command writes its files and keeps earlier ones."""

from __future__ import annotations

import json

import torch

from examples.vqa.__main__ import main
from examples.vqa.data import FILLERS, make_split
from examples.vqa.models import MODELS

from .conftest import import_extra


def test_each_question_names_the_shape_of_exactly_one_real_region():
    split = make_split(200, seed=3)
    # The embeddings are the task's: rebuild them as make_split does, and decode each region's shape.
    world = torch.Generator().manual_seed(0)
    colour_vectors = torch.randn(6, 24, generator=world)
    shape_vectors = torch.randn(8, 24, generator=world)
    word_vectors = torch.randn(FILLERS + 8, 16, generator=world)
    for b in range(len(split)):
        regions = split.regions[b][split.region_mask[b]]
        sums = colour_vectors[:, None] + shape_vectors[None]  # (colour, shape, features)
        nearest = ((regions[:, None, None] - sums) ** 2).sum(-1).flatten(1).argmin(-1)
        colours, shapes = nearest // 8, nearest % 8
        words = split.words[b][split.word_mask[b]]
        word_ids = ((words[:, None] - word_vectors) ** 2).sum(-1).argmin(-1)
        asked = [int(w) - FILLERS for w in word_ids if w >= FILLERS]
        assert len(asked) == 1
        assert len(set(shapes.tolist())) == len(shapes)  # distinct shapes: one region has the asked shape
        target = int(split.target[b])
        assert shapes[target] == asked[0]
        assert colours[target] == split.answers[b]


def test_every_model_ignores_the_padding():
    split = make_split(16, seed=4)
    garbage = make_split(16, seed=5)
    regions = torch.where(split.region_mask[..., None], split.regions, garbage.regions * 100)
    words = torch.where(split.word_mask[..., None], split.words, float("nan"))
    for name, build in MODELS.items():
        torch.manual_seed(0)
        model = build().eval()
        with torch.no_grad():
            clean = model(split.regions, split.region_mask, split.words, split.word_mask)
            poisoned = model(regions, split.region_mask, words, split.word_mask)
        torch.testing.assert_close(poisoned, clean, rtol=0, atol=0, msg=name)


def test_the_command_writes_its_files_and_refuses_a_used_folder(tmp_path, capsys):
    import_extra("matplotlib", "examples")  # the attention picture
    out = tmp_path / "run"
    arguments = ["--seeds", "0", "1", "--epochs", "1", "--train", "256", "--test", "64", "--out", str(out)]
    assert main(arguments) == 0
    results = json.loads((out / "results.json").read_text())
    assert set(results["results"]) == set(MODELS)
    assert all(len(runs) == 2 for runs in results["results"].values())
    assert "| BAN |" in (out / "table.md").read_text()
    assert (out / "attention.png").stat().st_size > 10_000
    assert main(arguments) == 2
    assert "holds another run's results" in capsys.readouterr().err
