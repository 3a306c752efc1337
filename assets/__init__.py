"""Data package: meshes, force-constant table, calibrated parameters (installed as ``twin.assets``)."""
