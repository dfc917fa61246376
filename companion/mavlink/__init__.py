"""The MAVLink edge: units, geodesy, links, autopilot profiles, target sources."""
