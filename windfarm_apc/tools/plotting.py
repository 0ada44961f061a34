"""Matplotlib set-up shared by every command that writes a PNG (no display needed)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402


def shade_true(ax, time_s, mask, label="saturated", color="tab:red", alpha=0.15):
    """Shade the spans of ``time_s`` where ``mask`` is true."""
    ax.fill_between(
        time_s,
        0,
        1,
        where=mask,
        transform=ax.get_xaxis_transform(),
        color=color,
        alpha=alpha,
        step="post",
        label=label,
        linewidth=0,
    )


__all__ = ["plt", "shade_true"]
