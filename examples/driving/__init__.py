"""BEEF (Ben-Younes et al., 2020) on a synthetic driving world: a driver that explains itself.

Run ``python -m examples.driving`` (the main job) or ``python -m examples.driving --help``.

Modules: :mod:`.timeline`, :mod:`.episodes`, :mod:`.scenario`, :mod:`.route`, :mod:`.render` and
:mod:`.world` make the world;
:mod:`.dataset` cuts it into samples; :mod:`.backbone` and :mod:`.model` are the network;
:mod:`.losses`, :mod:`.metrics` and :mod:`.training` train and score it; :mod:`.features` and
:mod:`.experiments` run the paper's studies; :mod:`.explain` draws drives; :mod:`.cli` parses the command
line and :mod:`.commands` runs it.
"""
