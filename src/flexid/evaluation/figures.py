"""The evaluation's own figure: free-run error against horizon for the network and the baselines
(the predicted-vs-measured panels are the training stage's, :mod:`flexid.training.figures`)."""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

PREDICTOR_STYLE = {"network": ("tab:red", "-"), "persistence": ("tab:gray", "--"), "linear_arx": ("tab:green", "-.")}
PREDICTOR_LABELS = {"network": "network", "persistence": "persistence", "linear_arx": "linear ARX",
                    "linear_arx_tuned": "linear ARX tuned"}


def horizon_figure(curves: dict[str, tuple[np.ndarray, np.ndarray]], title: str):
    """Free-run error against horizon: ``curves[predictor] = (horizon_s, mean NRMSE)``."""
    fig = Figure(figsize=(6, 3.6))
    ax = fig.subplots()
    for name, (horizon_s, nrmse) in curves.items():
        color, style = PREDICTOR_STYLE.get(name, (None, "-"))
        ax.plot(horizon_s, nrmse, color=color, ls=style, lw=1.4, label=PREDICTOR_LABELS.get(name, name))
    ax.set_xlabel("free-run horizon [s]")
    ax.set_ylabel("mean NRMSE over outputs")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig
