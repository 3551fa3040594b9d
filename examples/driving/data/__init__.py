"""Samples cut from drives (`.samples`: clips, blinker, trajectory, cause) and the loader of the real HDD
(`.hdd`, with `.frames`, `.safe_pickle` and `.errors`). Imports only `..world`."""
