"""Detectors, datasets, confidence manifolds and navigation networks."""

#: the navigation policies by name (:mod:`perception.navigation.policies`): the rows of the
#: paper's Table I, then ``approach``, our reference that is not in the paper
PAPER_POLICIES = ("static", "random", "classification", "proposed")
POLICIES = PAPER_POLICIES + ("approach",)
