"""The one exception type the CLI turns into a one-line error message and a non-zero exit."""


class NdpError(Exception):
    """A problem with the user's input (path, dataset, name, checkpoint), stated in one line."""
