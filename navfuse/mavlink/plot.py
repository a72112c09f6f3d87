"""Plot of what a stream reported: 1σ accuracies and the fix type over time."""

from __future__ import annotations


def plot_reported_accuracy(accuracy_log, bounds, title: str = "navfuse stream"):
    """Figure of horizontal/vertical/speed 1σ (log scale) with the fix-type bounds, and the fix type.

    ``accuracy_log``: (t, σ_h m, σ_v m, σ_speed m/s, fix type) rows;
    ``bounds``: :class:`navfuse.mavlink.config.FixTypeBounds`.
    """
    from matplotlib.figure import Figure  # no pyplot: the caller's backend (a notebook's inline one) is left alone
    import numpy as np

    log = np.asarray(accuracy_log, dtype=float).reshape(-1, 5)
    fig = Figure(figsize=(8, 5))
    (ax_sigma, ax_fix) = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1))
    t = log[:, 0]
    ax_sigma.semilogy(t, log[:, 1], label="horizontal 1σ (m)")
    ax_sigma.semilogy(t, log[:, 2], label="vertical 1σ (m)")
    ax_sigma.semilogy(t, log[:, 3], label="speed 1σ (m/s)")
    ax_sigma.axhline(bounds.fix3d_max_h_sigma_m, color="g", ls="--", lw=0.8, label="3D bound (horizontal)")
    ax_sigma.axhline(bounds.fix2d_max_h_sigma_m, color="r", ls="--", lw=0.8, label="2D bound (horizontal)")
    ax_sigma.set_ylabel("reported 1σ")
    ax_sigma.legend(fontsize=8)
    ax_sigma.set_title(title)
    ax_fix.step(t, log[:, 4], where="post")
    ax_fix.set_yticks([1, 2, 3], ["none", "2D", "3D"])
    ax_fix.set_ylim(0.5, 3.5)
    ax_fix.set_ylabel("fix type")
    ax_fix.set_xlabel("t (s, vehicle time)")
    fig.tight_layout()
    return fig
