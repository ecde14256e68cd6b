"""Built-in presets, shipped as the package data ``clmpc_app.presets`` (TOML files)."""
