"""Data only: this folder ships as the package `server.web` (pyproject.toml maps it); server.app serves it."""
