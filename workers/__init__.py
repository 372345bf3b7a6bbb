"""graspbandit."""
