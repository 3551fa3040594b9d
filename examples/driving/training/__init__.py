"""Joint training of driver and explainer (`.loop`, `.losses`), the presets (`.config`), checkpoints
(`.checkpoint`), runs that never overwrite each other (`.run_folder`) and torchrun (`.distributed`)."""
