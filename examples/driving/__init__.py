"""BEEF (Ben-Younes et al., 2020) on a synthetic driving world: a driver that explains itself.

Run ``python -m examples.driving`` (the main job) or ``python -m examples.driving --help``.

Modules: `.timeline`, `.episodes`, `.scenario`, `.route`, `.render` and
`.world` make the world;
`.dataset` cuts it into samples; `.backbone` and `.model` are the network;
`.losses`, `.metrics` and `.training` train and score it; `.features` and
`.experiments` run the paper's studies; `.explain` draws drives; `.cli` parses the command
line and `.commands` runs it.
"""
