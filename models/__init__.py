"""Data package: the stage's MJCF model (installed as ``twin.models``; located by ``twin.resources``)."""
