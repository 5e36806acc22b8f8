"""The ``recog`` subcommands, one module per concern; ``tools.cli`` assembles the parser."""
