"""Search instead of enumerate: Hypothesis-driven falsification of a requirement over a scenario's axes.

``railcert search FILE --requirement REQ --budget N`` (or ``expand: {search:
{...}}`` in the file) turns the ``vary`` axes into Hypothesis strategies
(:mod:`~railcert.harness.search.space`: grid indices of continuous ranges,
``sampled_from`` lists, constraints respected), runs each point the engine
draws as a normal case of a run directory (:mod:`~railcert.harness.search.points`),
takes the requirement failing as the property violation and lets Hypothesis's
shrinker reduce it to the simplest failing point (:mod:`~railcert.harness.search.engine`),
optionally bisects one parameter to its boundary with repeats
(:mod:`~railcert.harness.search.boundary`), and writes the minimal failing
case as a pinned scenario file (:mod:`~railcert.harness.search.session`).
"""

from railcert.harness.search.boundary import Boundary
from railcert.harness.search.engine import Evaluation
from railcert.harness.search.session import SearchResult, search
from railcert.harness.search.space import SearchInputError

__all__ = ["search", "SearchResult", "SearchInputError", "Evaluation", "Boundary"]
