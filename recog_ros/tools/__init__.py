"""The top layer: the ``recog`` command line and what only it runs (bench, demo, plots)."""
