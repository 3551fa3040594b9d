"""Samples cut from drives (`.samples`: clips, blinker, trajectory, cause) and the loader of the real HDD
(`.hdd`, with `.frames`, `.pickle_reader`, `.pickled_frame` and `.errors`). Imports only `..world`."""
