"""Studies on the twin: the paper's experiments (``experiments``), system identification
(``identification``), the design equations (``design``), the global calibration (``calibration``) and the
reproduction report (``report``). They receive plain values, never command-line arguments."""
