"""The Python reference of each loop of the generated C, per detector kind: the twin of
templates/loops/<kind>.c.j2, operation for operation in the C's order. ReferenceIds
(codegen/reference.py) is the IDS around them: the input checks, the context indicator, the
delay line, the threshold and the localization.

filter.py     every loop's filter: its state, input, residual, update and power
steady.py     the steady and the scheduled filter's step
scheduled.py  a scheduled loop's load context and its direction rules
replica.py    the saturating controller replica
coast.py      a loop's sample with a value missing

Each is a mixin of ReferenceIds: its methods use the arithmetic (self.a) and the row helpers
(self._row, self._terms, self._matvec) of the reference they belong to.
"""

from .coast import CoastStep
from .filter import FilterSteps, LoopState, deferred
from .replica import ReplicaStep
from .scheduled import ScheduledStep
from .steady import SteadyStep

__all__ = ["CoastStep", "FilterSteps", "LoopState", "ReplicaStep", "ScheduledStep", "SteadyStep", "deferred"]
