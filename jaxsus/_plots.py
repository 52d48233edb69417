"""Plot styles shared by the library's figures (`plot_montecarlo`) and the paper's
(`jaxsus.paper.plots`): one colour and one label per controller name."""

CONTROLLER_COLORS = {"passive": "0.35", "lqr": "tab:blue", "vic": "tab:red",
                     "skyhook": "tab:green"}
CONTROLLER_LABELS = {"passive": "Passive", "lqr": "LQR", "vic": "VIC", "skyhook": "Skyhook"}
