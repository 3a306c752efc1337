"""The plant: the MJCF model and its parameters through ``mujoco.MjSpec`` (``model``), the Lorentz-force gain
callback in Python and C (``actuator``), the flexure chain's closed-form derivation (``mechanics``) and the
stage's visual meshes (``geometry``)."""
