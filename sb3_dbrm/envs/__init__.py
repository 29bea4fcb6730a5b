"""Environments of the thesis, registered with gymnasium under the ``sb3_dbrm/`` namespace."""


def register_envs() -> None:
    """Register this package's environment ids (called on ``import sb3_dbrm``)."""
