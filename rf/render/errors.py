"""The one error type of the renderer: bad cameras, poses, sizes or inputs."""


class RenderError(ValueError):
    """A render request that cannot be honoured; the message names the offending value."""
