"""The tools the experiments use (``twin.experiments`` holds the experiments themselves): system identification
(``identification``), the loop's measurement (``loop_analysis``), the design equations (``design``), the plant's
coil force map (``force_map``), parameter-set comparisons (``compare``), the tolerances (``tolerances``), the
global calibration (``calibration``) and its uncertainty (``uncertainty``). They receive plain values, never
command-line arguments."""
