"""AM-CBF for Python, compiled from the project's Rust crates.

- ``amcbf.qp``: the differentiable convex QP layer (the CBF safety filter's QP) for numpy,
  with JAX (``amcbf.qp.jax``) and PyTorch (``amcbf.qp.torch``) adapters.
- ``amcbf.envs``: the project's scenarios with their CBF/HOCBF safety filter as Gymnasium
  environments, single and vectorised (importing it registers ``amcbf/Optimality-v0``,
  ``amcbf/Stability-v0`` and ``amcbf/Feasibility-v0``).
"""

__version__ = "0.1.0"
