"""Host-side geometry (numpy): pair search on a cell list. Imports nothing of mhwarp: the
physics (bonds at contacts) and the stages (bonds across gaps) both use it."""

from __future__ import annotations

import numpy as np


def pairs_within(position, radius, gap):
    """All pairs (i < j) with ``|x_j - x_i| - r_i - r_j <= gap`` [m], sorted, shape (P, 2)."""
    x = np.asarray(position, dtype=np.float64)
    r = np.asarray(radius, dtype=np.float64)
    n = len(r)
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    cell = 2.0 * r.max() + gap
    keys = np.floor((x - x.min(axis=0)) / cell).astype(np.int64)
    width = keys[:, 0].max() + 3
    cell_id = (keys[:, 1] + 1) * width + keys[:, 0] + 1
    order = np.argsort(cell_id, kind="stable")
    sorted_ids = cell_id[order]
    found = []
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            target = cell_id + dy * width + dx
            start = np.searchsorted(sorted_ids, target, side="left")
            stop = np.searchsorted(sorted_ids, target, side="right")
            counts = stop - start
            if counts.sum() == 0:
                continue
            i = np.repeat(np.arange(n), counts)
            offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
            j = order[np.repeat(start, counts) + offsets]
            keep = i < j
            i, j = i[keep], j[keep]
            d = np.linalg.norm(x[j] - x[i], axis=1)
            keep = d - r[i] - r[j] <= gap
            found.append(np.stack([i[keep], j[keep]], axis=1))
    pairs = np.concatenate(found) if found else np.zeros((0, 2), dtype=np.int64)
    pairs = np.unique(pairs, axis=0)
    return pairs.astype(np.int64)
