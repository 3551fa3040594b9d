"""Explanations as sentences, the paper's BDD-X setting: the captioned world (`.segments`, `.grammar`,
`.controls`), its vocabulary and data (`.vocabulary`, `.data`, `.bddx` for the real BDD-X), the driver and
the captioning model (`.driver`, `.model`, `.decoder`), metrics (`.metrics`) and the whole run
(`.pipeline`)."""
