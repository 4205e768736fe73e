"""Vision micro-force sensing: frames in, :class:`ForceReading` out. Never sees ground truth."""
