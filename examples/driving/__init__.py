"""BEEF (Ben-Younes et al., 2020) on a synthetic driving world: a driver that explains itself.

Run ``python -m examples.driving`` (the main job) or ``python -m examples.driving --help``.

The folders are the pipeline, in the order the data flows; each imports only the ones before it
(``tests/driving/test_layout.py`` checks it):

1. `.world`: the synthetic world and its drives;
2. `.data`: samples cut from drives, and the HDD loader;
3. `.model`: the R(2+1)D driver and its explainers (BEEF and the baselines);
4. `.training`: joint training, presets, checkpoints;
5. `.evaluation`: predictions, metrics and pictures of a trained model;
6. `.studies`: the paper's tables (fusions, layers, a missing feature);
7. `.captions`: the natural-language explanations (and the BDD-X loader);
8. `.cli`: the command line.
"""
