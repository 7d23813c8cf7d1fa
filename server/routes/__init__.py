"""HTTP routers the server app mounts (one module per concern)."""
