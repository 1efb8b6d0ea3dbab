"""The class every solve plugin derives from: ``solve`` on a :class:`SolveProblem`, ``run`` around it."""

from __future__ import annotations

from vggtface.plugin import Inputs, Params, Plugin, Result

from .problem import SolveProblem, from_inputs
from .solution import Solution


class SolverPlugin(Plugin):
    """A solve plugin: :meth:`solve` maps a problem (float64 arrays) to a :class:`Solution`;
    :meth:`run` builds the problem from the stage's inputs and stores the solution (float32
    arrays, the confidence, the report). A benchmark calls :meth:`solve` on problems it made."""

    stage = "solve"

    def solve(self, problem: SolveProblem, params: Params) -> Solution:
        raise NotImplementedError

    def run(self, inputs: Inputs, params: Params) -> Result:
        problem = from_inputs(inputs)
        return self.solve(problem, params).to_result(problem)
