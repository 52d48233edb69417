"""What the benchmark measures: the problem sizes of each mode and the targets it reports.

Kept free of JAX imports: the parent process and the numba worker read it too.
The soil and the metric names come from `jaxsus` itself, where JAX is loaded anyway.
"""

DT = 1e-3  # s: the control period (the ECU rate; jaxsus.Model's default)
ROAD_CLASS, SPEED, SEED = "C", 20.0, 0  # ISO 8608 class, m/s, generate_roads seed
# The VIC parameters the gradient is taken with respect to.
VIC_PARAMS = ("C_base", "M_base", "K_base", "alpha", "beta", "gamma", "lambda_", "epsilon")

CONFIGS = {
    "full": {
        "n_roads": 1024, "n_steps": 10_000, "repeats": 3,
        "grad_n_roads": 1024, "grad_n_steps": 10_000, "grad_repeats": 2,
        "grad_K": [None, 10, 100, 1000], "grad_K_multi": [100], "grad_headline_K": 100,
        "scaling_batches": [16, 64, 256, 1024, 4096], "scaling_steps": 2000, "scaling_repeats": 3,
        "numpy_steps": 2000, "ivp_steps": 1000,
        "processes": 3,  # fresh processes per forward and headline-gradient measurement
        # issue 29: the tuning step as `jaxsus tune` runs it (benchmarks/tune_step.py)
        "tune_sizes": [1, 16, 64, 256, 1024, 4096], "tune_duration": 10.0, "tune_repeats": 3,
    },
    "quick": {
        "n_roads": 128, "n_steps": 2000, "repeats": 2,
        "grad_n_roads": 128, "grad_n_steps": 2000, "grad_repeats": 2,
        "grad_K": [None, 100], "grad_K_multi": [], "grad_headline_K": 100,
        "scaling_batches": [16, 64, 256], "scaling_steps": 500, "scaling_repeats": 2,
        "numpy_steps": 1000, "ivp_steps": 200,
        "processes": 1,
        "tune_sizes": [16, 64], "tune_duration": 2.0, "tune_repeats": 2,
    },
}

TARGETS = {
    "forward_speedup_vs_numba": 3.0,  # >=
    # issue 29 (replaces "gradient <= 3 x the forward", which rewarded a slower forward):
    # gradient throughput at 1024 roads x 10 s (all cores, headline remat_segment, the
    # peers' six metrics) / the SoA numba peer's forward throughput in the same run
    "grad_vs_soa_numba_forward": 0.5,  # >=
    "tune_step_64_s": 0.15,  # <= s: a 64-road x 10 s tuning gradient step (jaxsus tune's)
    "compile_s": 10.0,  # <=
    "float32_speed_ratio": 1.0,  # >= (f32 throughput / f64 throughput)
    "float32_rel_diff": 0.01,  # <=
    "jax_vs_numba_rel_diff": 1e-9,  # ~
    # issue 13, against the strongest peers (peers_soa.py, peer_simd.c), float64, all cores
    "forward_speedup_vs_soa_numba": 1.5,  # >=
    "forward_ratio_vs_simd_c": 0.8,  # >= (issue 29 raised it from 0.7)
    "float32_speed_ratio_issue13": 1.5,  # >= (jaxsus f32 throughput / f64 throughput)
}

BYTES_PER_ROAD_STEP_NO_REMAT = 1000  # measured ~720 B on CPU float64; used to skip if RAM is short
