"""Design solver for Theorem 4.1: pick r, θ_i and the conflict radii r̄_i from (9)-(10).

Import everything from here (``from shields.conditions import design, Design, ...``); the
modules of the package hold, one responsibility each:

- :mod:`.formulas`: the closed forms of the paper's conditions -- the θ_i interval
  (:func:`theta_upper_bound`), the slack of (10) (:func:`condition_10_slack`, with its
  derivation from (6)), the certified bound of Lemma 4.1 (:func:`lemma_slack`) and the exact
  search for the smallest admissible θ_i;
- :mod:`.record`: the :class:`Design` record (derived quantities, :meth:`Design.verify`,
  ``to_dict`` / ``from_dict``);
- :mod:`.solver`: :func:`design` (the objective :data:`OBJECTIVE_MINIMAX`, the paper's numbers,
  sampled data and N agents are in its docstring) and :func:`crosstalk_tolerance`;
- :mod:`.cli`: the command line :func:`main`; :mod:`.sampled`: the sampled-data condition (S1);
  :mod:`.crosstalk`: the N-agent crosstalk share (:func:`largest_crosstalk`); :mod:`._inputs`:
  the input checks and :class:`InfeasibleDesignError`.

Run ``python -m shields.conditions --help`` for the command-line front end.
"""

from __future__ import annotations

from shields.conditions._inputs import InfeasibleDesignError
from shields.conditions.cli import main
from shields.conditions.crosstalk import largest_crosstalk
from shields.conditions.formulas import condition_10_slack, lemma_slack, theta_upper_bound
from shields.conditions.record import Design
from shields.conditions.solver import OBJECTIVE_MINIMAX, crosstalk_tolerance, design

__all__ = [
    "Design",
    "InfeasibleDesignError",
    "design",
    "condition_10_slack",
    "crosstalk_tolerance",
    "largest_crosstalk",
    "lemma_slack",
    "theta_upper_bound",
    "OBJECTIVE_MINIMAX",
    "main",
]
