"""Embedded C controller: the discrete per-drone controller, its C code and build folder.

* :mod:`symform.codegen.discrete` — the sampled controller as CasADi functions built from
  :class:`symform.law.DroneLaw`, and its Python reference step (the C wrapper's rules);
* :mod:`symform.codegen.cgen` — C generation, the C API, the build folder, the ctypes loader;
* :mod:`symform.codegen.sil` — software-in-the-loop runs of a scenario's formation;
* :mod:`symform.codegen.cli` — the ``symform codegen`` subcommand.
"""
from .discrete import ControllerSpec, DiscreteController, Discretisation, spec_from_scenario

__all__ = ["ControllerSpec", "DiscreteController", "Discretisation", "spec_from_scenario"]
