"""The one palette of the views and plots (ParaView script, matplotlib pictures, the run's
and the campaign's figures), and matplotlib, imported lazily on the Agg backend. Imports
nothing of mhwarp."""

from __future__ import annotations

# Break modes, index = break_mode (mhwarp.kernels.BREAK_MODE_NAMES): intact, tension,
# compression, shear, rolling.
MODE_COLOURS = ["#3a6ea5", "#d62728", "#7b3fb5", "#ff9f1c", "#2ca02c"]
DIVERGING = ["#3b4cc0", "#d4d4d4", "#b40426"]  # signed values: negative, zero, positive (ParaView's Cool to Warm)
SEQUENTIAL = ["#f2e6b1", "#3b0f70"]           # magnitudes: zero (not white: it shows on the background), top
BEYOND = ["#0b1245", "#4a0010"]               # beyond the clipped range: below, above
COMPRESSION = ["#fdd49e", "#b30000"]          # contact compression: zero, top
TENSION = ["#c6dbef", "#08519c"]              # bond tension: zero, top
PLAIN_DISK = "#dedad0"                        # the disks under the force chains
CLIP_PERCENTILE = 98                          # colour ranges end at this percentile of |value|


def pyplot():
    """matplotlib.pyplot on the Agg backend (files, no display)."""
    import matplotlib  # lazy: matplotlib takes 1 s to import, for the figures only
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: as above
    return plt


def have_matplotlib():
    try:
        import matplotlib  # noqa: F401  (lazy: whether it is installed, without importing pyplot)
    except ImportError:
        return False
    return True
