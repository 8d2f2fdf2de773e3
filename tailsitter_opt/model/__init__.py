"""The tail-sitter model: vehicle, state layout, dynamics, attitude, aero, propulsion, effects."""
