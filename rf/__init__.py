"""Reality Fusion core library: splat scenes, frames, RGB-D fusion, robot links, simulator, renderer.

No web code lives here; the FastAPI/viser server in `server/` is built on top of this package.
"""

__version__ = "0.1.0"
