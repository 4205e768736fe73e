"""Controllers: force-guided autopilot, force -> current actuation, scripted commands."""
