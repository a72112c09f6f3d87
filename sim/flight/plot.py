"""A one-page plot of a flight: ground track, altitude, speeds, attitude."""

from __future__ import annotations

import numpy as np


def euler_from_q_nb(q_nb: np.ndarray) -> np.ndarray:
    """ZYX Euler angles ``[n, 3]`` (roll, pitch, yaw; rad) of body→NED quaternions ``[n, 4]``."""
    w, x, y, z = np.moveaxis(np.asarray(q_nb), -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def plot_flight(log, *, max_points: int = 5000):
    """A bare matplotlib ``Figure`` (no pyplot) of ``log`` (a :class:`navfuse.records.FlightLog`). Does not save it."""
    from matplotlib.figure import Figure  # no pyplot: the caller's backend (a notebook's inline one) is left alone

    truth = log.truth
    stride = max(1, len(truth) // max_points)
    tr = truth[::stride]
    t = tr["t"]
    fig = Figure(figsize=(13, 8.5), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, width_ratios=[1.1, 1.0])
    ax_track = fig.add_subplot(grid[:, 0])
    ax_alt = fig.add_subplot(grid[0, 1])
    ax_speed = fig.add_subplot(grid[1, 1], sharex=ax_alt)
    ax_att = fig.add_subplot(grid[2, 1], sharex=ax_alt)

    scenario = log.metadata.get("scenario", {})
    route = scenario.get("route", {})
    ax_track.plot(tr["p_ned"][:, 1], tr["p_ned"][:, 0], lw=1.2, label="flown (truth)")
    if route.get("waypoints_ne_m"):
        wp = np.array(route["waypoints_ne_m"], dtype=float)
        closed = np.vstack([wp, wp[:1]]) if route.get("loop", True) else wp
        ax_track.plot(closed[:, 1], closed[:, 0], "k--", lw=0.8, label="route")
        ax_track.scatter(wp[:, 1], wp[:, 0], c="k", s=25, zorder=3)
        for i, (n, e) in enumerate(wp):
            ax_track.annotate(f"WP{i}", (e, n), textcoords="offset points", xytext=(5, 5), fontsize=8)
    ax_track.plot(tr["p_ned"][0, 1], tr["p_ned"][0, 0], "g^", ms=9, label="start")
    ax_track.plot(tr["p_ned"][-1, 1], tr["p_ned"][-1, 0], "rs", ms=7, label="end")
    ax_track.set_xlabel("east from origin [m]")
    ax_track.set_ylabel("north from origin [m]")
    ax_track.set_aspect("equal", adjustable="datalim")
    ax_track.grid(True, alpha=0.3)
    ax_track.legend(loc="best", fontsize=8)
    origin = log.origin
    ax_track.set_title(
        f"{scenario.get('name', 'flight')} — {scenario.get('airframe', '')}, "
        f"origin {origin.lat_deg:.4f}°N {origin.lon_deg:.4f}°E, seed {log.metadata.get('seed', '?')}"
    )

    ax_alt.plot(t, tr["h_agl_m"], lw=1.0, label="AGL (truth)")
    if len(log.baro):
        ax_alt.plot(log.baro["t"], log.baro["alt_m"] - origin.h_m, ".", ms=1.0, alpha=0.5, label="baro − ground")
    if route.get("altitude_agl_m"):
        ax_alt.axhline(route["altitude_agl_m"], color="k", ls="--", lw=0.8, label="commanded")
    ax_alt.set_ylabel("height [m]")
    ax_alt.legend(loc="best", fontsize=8, markerscale=8)

    ground_speed = np.hypot(tr["v_ned"][:, 0], tr["v_ned"][:, 1])
    ax_speed.plot(t, tr["airspeed_mps"], lw=1.0, label="true airspeed")
    ax_speed.plot(t, ground_speed, lw=1.0, label="ground speed")
    if route.get("speed_mps") is not None:
        ax_speed.axhline(route["speed_mps"], color="k", ls="--", lw=0.8, label="commanded")
    ax_speed.set_ylabel("speed [m/s]")
    ax_speed.legend(loc="best", fontsize=8)

    euler_deg = np.degrees(euler_from_q_nb(tr["q_nb"]))
    for k, name in enumerate(("roll", "pitch")):
        ax_att.plot(t, euler_deg[:, k], lw=0.9, label=name)
    ax_att.set_ylabel("roll, pitch [deg]")
    ax_yaw = ax_att.twinx()
    ax_yaw.plot(t, euler_deg[:, 2], ".", ms=1.0, color="0.45", label="yaw")  # dots: no lines across ±180° wraps
    ax_yaw.set_ylabel("yaw [deg]")
    ax_yaw.set_ylim(-185, 185)
    ax_att.set_xlabel("time [s]")
    ax_att.legend(loc="upper left", fontsize=8)
    ax_yaw.legend(loc="upper right", fontsize=8, markerscale=8)
    for ax in (ax_alt, ax_speed, ax_att):
        ax.grid(True, alpha=0.3)
    return fig
