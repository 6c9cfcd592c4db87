"""The default cohort's fitted population parameters: written by ``python -m sim_backend.calibrate --fit --write``.

Do not edit by hand; rerun the calibration (docs/sim_backend.md, "Calibration").
"""

#: Cohort fields fitted to the chapter's tables (the other fields keep their defaults).
FITTED = {
    "reach_distance_mean": 0.133256,
    "stiffness_median": 236.767128,
    "damping_median": 7.344888,
    "expected_inertia_median": 3.259029,
    "expected_inertia_log_sd": 0.033664,
    "stiffness_log_sd": 0.540647,
    "vigor_exponent": 2.420679,
    "percept_tau": 1.741513,
    "resistance_feedforward": 0.084006,
    "feedforward_speed": 0.017483,
    "maneuver_intercept": 4.123263,
    "maneuver_effort_weight": 4.323735,
    "maneuver_difficulty_weight": 1.621727,
    "maneuver_difficulty_log_sd": 0.440864,
    "maneuver_noise_sd": 0.15,
    "maneuver_bias_sd": 0.16279,
}

#: How the values above were obtained.
PROVENANCE = {
    "command": "python -m sim_backend.calibrate --fit --write",
    "n_subjects": 10,
    "motor": "kept from the start cohort",
    "rating_cost": 2.113531,
    "seconds": 132.8,
}
