"""Built-in presets (TOML), installed as the package data ``clmpc_app.builtin_presets``."""
