"""Closed-loop simulation: set-points, controller, turbulence, simulator."""
