"""fw built-in anomaly detectors (kind ``detector``: Algorithm 1's first stage)."""
