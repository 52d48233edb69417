"""The paper's reported numbers (docs/model.md section 8: ISO C soft soil, 20 m/s).

They came from vehicle, soil and VIC parameters we do not have, so ours are
shown beside them, never tuned to them.
"""

PAPER_RELATIVE_TO_PASSIVE = {
    # metric: {controller: ratio to passive on the same road}
    "rms_body_acc": {"lqr": 0.901, "vic": 0.531},
    "rms_susp_defl": {"vic": 1.114},
    "rms_tire_defl": {"lqr": 1.046, "vic": 0.997},
}
PAPER_MEAN_POWER_W = {"lqr": 28.2, "vic": 14.5}
PAPER_PEAK_SUSP_DEFL_BOUND_M = 0.030  # all peaks within +-30 mm
PAPER_FREQUENCY = {"body_resonance_hz": 1.5, "wheel_hop_hz": 11.0,
                   "wheel_hop_peak_db_rigid": 54.0, "wheel_hop_peak_db_soft": 48.0}
PAPER_SOIL_N = 1.18  # the identified soil's exponent, the one number of its Table 1 in the text
# The paper's text (sec. 4) on its fixed-impedance sweeps, Figs 7-9: (parameter, metric) -> trend.
PAPER_SWEEP_TRENDS = {("K_base", "rms_body_acc"): "barely changes",
                      ("K_base", "rms_susp_defl"): "rises then levels off",
                      ("M_base", "rms_body_acc"): "falls substantially",
                      ("M_base", "rms_susp_defl"): "rises monotonically",
                      ("C_base", "rms_body_acc"): "falls monotonically",
                      ("C_base", "rms_susp_defl"): "has a minimum"}
