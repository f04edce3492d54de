"""The base of every error jaxnav raises on purpose: catch ``JaxnavError`` for a clean one-line report."""


class JaxnavError(Exception):
    """A problem with the user's input, files or run, explained in its message (no traceback needed)."""


__all__ = ["JaxnavError"]
