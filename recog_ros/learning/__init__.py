"""Learning: training samples from recordings (``samples``), ``train`` and ``evaluate``."""
