"""The twin in other tools: an FMI 2.0 co-simulation FMU of the stage (``fmu``, ``export``) and python-control objects
of the controller, the identified plant and the measured loop (``control``)."""
