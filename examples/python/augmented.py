"""The paper's augmented law in numpy: free reflections on the interaction tree, plus the
leader pulled onto its mirror line (formation/src/law.rs, `AgentLaw::command`):

    u_i = sum_j (tau_ij p_j - p_i) - [i is the leader] (I - tau_l) p_i

over the tree neighbours j of i (the cycle C_n minus `removed_edge`), where tau_ij is the
reflection swapping labels i and j and tau_l the leader's self-reflection. It reads only its
tree neighbours among those the run gives it. For benchmarks: the same law as the built-in
one, not bit for bit the same floats.

[controller.params] (as the scenario's own fields of the same names, which a controller is not
told): `leader` (default 1), `removed_edge` (default [n, 1]), `phi0` (default 0.0),
`orientation` ("ccw" or "cw", default "ccw").
"""

import numpy as np

import formation_runtime as fr


def reflection_across(angle):
    """The mirror through the origin at `angle` (geometry.rs, `reflection_across`)."""
    c, s = np.cos(2.0 * angle), np.sin(2.0 * angle)
    return np.array([[c, s], [s, -c]])


class Augmented:
    def __init__(self):
        self.params, self.law = {}, None

    def init(self, params):
        self.params = params
        self.law = None

    def setup(self, obs):
        """This agent's rows of obs.neighbours, their taus and its anchor (once)."""
        n, i = obs.n, obs.id - 1
        phi0 = float(self.params.get("phi0", 0.0))
        o = -1.0 if self.params.get("orientation", "ccw") == "cw" else 1.0
        a, b = (int(x) - 1 for x in self.params.get("removed_edge", [n, 1]))
        cycle = dict.fromkeys(((i - 1) % n, (i + 1) % n))
        tree = [j for j in cycle if j != i and {i, j} != {a, b}]
        ids = list(obs.neighbour_ids)
        missing = [j + 1 for j in tree if j + 1 not in ids]
        if missing:
            raise ValueError(f"agent {i + 1} does not read its tree neighbours {missing}")
        rows = [ids.index(j + 1) for j in tree]
        taus = [reflection_across(phi0 + o * np.pi * ((i + j) % n) / n) for j in tree]
        anchor = np.zeros((2, 2))
        if i == int(self.params.get("leader", 1)) - 1:
            anchor = np.eye(2) - reflection_across(phi0 + o * 2.0 * np.pi * i / n)
        # u = [tau_1 tau_2] [p_j1; p_j2] - (k I + anchor) p_i: two products per tick.
        pulls = np.hstack(taus) if taus else np.zeros((2, 0))
        own = -(len(tree) * np.eye(2) + anchor)
        every_row = rows == list(range(len(ids)))
        self.law = (None if every_row else np.array(rows, dtype=np.intp), pulls, own)

    def step(self, obs):
        if self.law is None:
            self.setup(obs)
        rows, pulls, own = self.law
        q = obs.neighbours if rows is None else obs.neighbours[rows]
        return pulls @ q.ravel() + own @ obs.position


if __name__ == "__main__":
    fr.serve(Augmented())
