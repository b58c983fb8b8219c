"""Tolerances of the Warp backend of the beyond-the-paper functions (issue 4), keyed as tolerances.py.

Entropies (multiscale, continuity, descriptor entropies) use tolerances.ENTROPY's "warp" rows. The rest
match the JAX rows of tolerances.py and were measured on the test scenes: float64 curvature within
8e-11 1/m of the reference's (|H| up to 400 1/m on 20 x 24 frames: relative 2e-13), float32 within
0.07 1/m (each second difference of a 0.7 m depth carries ~1e-7 m of rounding, as for JAX); float64
descriptors within 3e-14 (direct sums against the reference's integral images).
"""
CURVATURE = {
    ("float64", "warp"): (1e-7, 1e-8),
    ("float32", "warp"): (0.5, 2e-3),
}
DESCRIPTORS = {
    ("float64", "warp"): (1e-9, 1e-9),
    ("float32", "warp"): (2e-4, 1e-5),
}
GRASP = {
    ("float64", "warp"): (1e-8, 1e-7),
    ("float32", "warp"): (2e-3, 1e-3),
}
