"""Assets served by the dashboard (the aircraft mesh); loaded with importlib.resources."""
