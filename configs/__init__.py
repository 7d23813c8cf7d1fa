"""Data only: this folder ships as the package `rf.configs` (pyproject.toml maps it); rf.config_files finds it."""
