"""Forward Euler of a Python controller's `step`, as a lockstep run computes it.

Usage: euler_controller.py CONTROLLER.py < CASE.json, CASE being
{"p0": [[x, y], ...], "neighbours": [[j, ...], ...] (1-based, per agent), "dt": DT,
 "steps": STEPS, "params": {...}}. Prints the final positions as JSON (floats as `repr`
writes them, which read back exactly).

Each agent's observation has the attributes of `formation_runtime.Observation`, of the same
types and shapes (float64 arrays of shape (2,) and (k, 2), C-ordered); the controller file is
imported as a module, its `if __name__ == "__main__"` part not run.
"""

import importlib.util
import json
import sys

import numpy as np


class Observation:
    pass


def load(path):
    spec = importlib.util.spec_from_file_location("controller_under_test", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main():
    step = load(sys.argv[1]).step
    case = json.load(sys.stdin)
    p = np.array(case["p0"], dtype=np.float64)
    n = len(p)
    dt = float(case["dt"])
    reads = [np.array(ids, dtype=np.intp) - 1 for ids in case["neighbours"]]
    observations = []
    for i in range(n):
        obs = Observation()
        obs.dt, obs.id, obs.n, obs.params = dt, i + 1, n, case["params"]
        obs.neighbour_ids = tuple(int(j) for j in case["neighbours"][i])
        observations.append(obs)
    u = np.zeros((n, 2))
    for k in range(case["steps"]):
        for i, obs in enumerate(observations):
            obs.tick, obs.t = k, k * dt
            obs.position = p[i].copy()
            obs.neighbours = p[reads[i]]
            u[i] = np.asarray(step(obs), dtype=np.float64)
        p += dt * u
    print(json.dumps(p.tolist()))


if __name__ == "__main__":
    main()
