"""Visualization: live streaming of runs to the Rerun viewer and its blueprint (``streaming``), and
matplotlib figures of runs (``plots``)."""
