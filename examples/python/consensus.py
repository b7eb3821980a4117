"""Displacement consensus onto a regular polygon (not the paper's law).

Every agent steers so that the offsets p_i - d_i agree, d_i being vertex i of a regular
polygon of radius `radius` about the origin:

    u_i = gain * sum_j ((p_j - d_j) - (p_i - d_i))   over the neighbours j it reads.

On any connected neighbourhood (tree, cycle, all) the swarm reaches the polygon, moved to the
mean of its initial offsets. `gain` (default 1.0) and `radius` (default 5.0) come from the
scenario's [controller.params].
"""

import functools

import numpy as np

import formation_runtime as fr


@functools.lru_cache(maxsize=None)
def polygon(n, radius):
    """d_1 .. d_n as rows (kept across ticks: read only)."""
    angles = 2.0 * np.pi * np.arange(n) / n
    return radius * np.column_stack((np.cos(angles), np.sin(angles)))


def step(obs):
    gain = float(obs.params.get("gain", 1.0))
    d = polygon(obs.n, float(obs.params.get("radius", 5.0)))
    d_j = d[np.asarray(obs.neighbour_ids) - 1]
    offsets = (obs.neighbours - d_j) - (obs.position - d[obs.id - 1])
    return gain * offsets.sum(axis=0)


if __name__ == "__main__":
    fr.serve(step)
