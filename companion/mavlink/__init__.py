"""The MAVLink edge: units, geodesy, transports, links, autopilot profiles, target sources."""
