"""The default cohort's fitted population parameters: written by ``python -m sim_backend.calibrate --fit --write``.

Do not edit by hand; rerun the calibration (docs/sim_backend.md, "Calibration").
"""

#: Cohort fields fitted to the chapter's tables (the other fields keep their defaults).
FITTED = {
    "reach_distance_mean": 0.136507,
    "stiffness_median": 220.594757,
    "damping_median": 4.093627,
    "expected_inertia_median": 2.140873,
    "expected_inertia_log_sd": 0.001678,
    "stiffness_log_sd": 0.564484,
    "vigor_exponent": 1.313068,
    "percept_tau": 1.409026,
    "resistance_feedforward": 0.112921,
    "feedforward_speed": 0.032406,
    "maneuver_intercept": 4.134873,
    "maneuver_effort_weight": 3.7808,
    "maneuver_difficulty_weight": 1.572183,
    "maneuver_difficulty_log_sd": 0.46594,
    "maneuver_noise_sd": 0.15,
    "maneuver_bias_sd": 0.147236,
}

#: How the values above were obtained.
PROVENANCE = {
    "command": "python -m sim_backend.calibrate --fit --write",
    "n_subjects": 10,
    "seed": 0,
    "motor_cost": 1.200264,
    "motor_evaluations": 3968,
    "rating_cost": 1.991155,
    "seconds": 558.9,
}
