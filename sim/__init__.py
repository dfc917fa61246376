"""The world that stands in for reality: engagement simulator, target maneuvers, fake autopilot."""
