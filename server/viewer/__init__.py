"""The viser 3D view hosted by the server."""
