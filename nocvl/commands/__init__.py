"""One module per ``nocvl`` sub-command: ``add_arguments(parser)`` and ``run(args)``."""
