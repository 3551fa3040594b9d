"""The command line, on top of everything: the parser (`.parser`, `.caption_parser`), what each command
does (`.commands`, `.caption_commands`) and the shared options (`.options`)."""
