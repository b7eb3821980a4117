"""A step that does nothing: what a run costs with the binding alone (the report's
`agents[].controller_us` is then the cost of one call from Rust into Python and back)."""

import formation_runtime as fr


def step(obs):
    return (0.0, 0.0)


if __name__ == "__main__":
    fr.serve(step)
