"""Plots the service draws for the dashboard (matplotlib, rendered to SVG)."""

from __future__ import annotations

import io
from datetime import UTC, datetime

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def drift_svg(points: list[tuple[float, dict]], threshold_mm: float,
              threshold_deg: float) -> bytes:
    """Drift of verify runs over time: translation [mm] and rotation [deg] each against
    its threshold (dashed), exceeded runs in red.

    Parameters
    ----------
    points : ``(finished_at unix time [s], drift)`` with ``drift`` holding
        ``translation_mm``, ``rotation_deg`` and ``exceeded``.
    threshold_mm, threshold_deg : the config's ``api.verify`` drift limits.
    """
    points = sorted(points, key=lambda p: p[0])
    times = [datetime.fromtimestamp(t, UTC) for t, _ in points]
    fig, axes = plt.subplots(1, 2, figsize=(9, 2.6))
    for ax, key, limit, label in (
        (axes[0], "translation_mm", threshold_mm, "translation drift [mm]"),
        (axes[1], "rotation_deg", threshold_deg, "rotation drift [deg]"),
    ):
        values = [float(d.get(key) or 0.0) for _, d in points]
        colors = ["#c62828" if d.get("exceeded") else "#2e7d32" for _, d in points]
        if points:
            ax.plot(times, values, color="#90a4ae", linewidth=1)
            ax.scatter(times, values, c=colors, s=16, zorder=3)
        else:
            ax.text(0.5, 0.5, "no verify runs yet", ha="center", va="center",
                    transform=ax.transAxes, color="#607d8b")
        ax.axhline(limit, color="#c62828", linestyle="--", linewidth=1, label=f"limit {limit}")
        ax.set_title(label, fontsize=9)
        ax.set_ylim(bottom=0)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7, loc="upper left")
        fig.autofmt_xdate()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="svg")
    plt.close(fig)
    return buf.getvalue()
